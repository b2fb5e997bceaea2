//! The scenario presets shipped inside the binary (like `config/default.toml`), so a station
//! started anywhere can list and run them; a `--scenarios` directory adds to them.

/// `(name, TOML text)` of every embedded preset.
pub(crate) const PRESETS: [(&str, &str); 4] = [
    (
        "monomodal-regulation",
        include_str!("../../config/scenarios/monomodal-regulation.toml"),
    ),
    (
        "monomodal-tracking",
        include_str!("../../config/scenarios/monomodal-tracking.toml"),
    ),
    (
        "multimodal-regulation",
        include_str!("../../config/scenarios/multimodal-regulation.toml"),
    ),
    (
        "multimodal-tracking",
        include_str!("../../config/scenarios/multimodal-tracking.toml"),
    ),
];

/// The embedded preset `name`.
pub fn preset(name: &str) -> Option<&'static str> {
    PRESETS.iter().find(|(n, _)| *n == name).map(|(_, t)| *t)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_preset_loads_and_is_named_as_its_file() {
        for (name, text) in PRESETS {
            let cfg = crate::config::Config::from_layers(Some((name, text)), &[]).unwrap();
            assert_eq!(cfg.name, name);
        }
        assert!(preset("monomodal-tracking").is_some());
        assert!(preset("nope").is_none());
    }
}
