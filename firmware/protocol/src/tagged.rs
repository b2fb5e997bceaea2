//! Deserialization of internally tagged enums (`{"type":"drive", ...}`) without an allocator.
//!
//! serde's derived internally tagged enums buffer the whole object (they need `alloc`) and call
//! `deserialize_any` (which serde-json-core does not support). Our encoders always write the
//! `"type"` key first, so the decoder reads that first key, picks the variant, and hands the rest
//! of the same map to the variant's payload struct through `MapAccessDeserializer`. This works
//! identically with serde-json-core and serde_json.

/// Implements `Deserialize` for a tagged enum whose variants are newtypes around payload structs
/// (or unit variants).
macro_rules! tagged_deserialize {
    (
        $enum_name:ident, $expecting:literal,
        newtype { $($nv:ident => $nty:ty),* $(,)? }
        unit { $($uv:ident),* $(,)? }
    ) => {
        impl<'de> serde::Deserialize<'de> for $enum_name {
            fn deserialize<D>(deserializer: D) -> Result<Self, D::Error>
            where
                D: serde::Deserializer<'de>,
            {
                #[derive(serde::Deserialize)]
                #[serde(rename_all = "snake_case")]
                enum Kind {
                    $($nv,)*
                    $($uv,)*
                }

                #[derive(serde::Deserialize)]
                #[allow(dead_code)]
                struct Empty {}

                struct TypeKey;
                impl<'de> serde::de::DeserializeSeed<'de> for TypeKey {
                    type Value = ();
                    fn deserialize<D2>(self, d: D2) -> Result<(), D2::Error>
                    where
                        D2: serde::Deserializer<'de>,
                    {
                        struct V;
                        impl serde::de::Visitor<'_> for V {
                            type Value = ();
                            fn expecting(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
                                f.write_str("the key \"type\" first")
                            }
                            fn visit_str<E: serde::de::Error>(self, v: &str) -> Result<(), E> {
                                if v == "type" {
                                    Ok(())
                                } else {
                                    Err(E::custom("first key must be \"type\""))
                                }
                            }
                        }
                        d.deserialize_identifier(V)
                    }
                }

                struct MsgVisitor;
                impl<'de> serde::de::Visitor<'de> for MsgVisitor {
                    type Value = $enum_name;
                    fn expecting(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
                        f.write_str($expecting)
                    }
                    fn visit_map<A>(self, mut map: A) -> Result<$enum_name, A::Error>
                    where
                        A: serde::de::MapAccess<'de>,
                    {
                        if map.next_key_seed(TypeKey)?.is_none() {
                            return Err(serde::de::Error::missing_field("type"));
                        }
                        let kind: Kind = map.next_value()?;
                        let rest = serde::de::value::MapAccessDeserializer::new(map);
                        match kind {
                            $(Kind::$nv => {
                                <$nty as serde::Deserialize>::deserialize(rest).map($enum_name::$nv)
                            })*
                            $(Kind::$uv => {
                                <Empty as serde::Deserialize>::deserialize(rest).map(|_| $enum_name::$uv)
                            })*
                        }
                    }
                }

                deserializer.deserialize_map(MsgVisitor)
            }
        }
    };
}

pub(crate) use tagged_deserialize;
