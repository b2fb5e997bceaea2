//! A recording's tables as typed columns (whole integers, floats, text), read row by row
//! through the one reader ([`super::reader`]: CSV or Parquet, a torn end dropped and reported
//! the same way): what the Python binding turns into data frames without a copy per value.
//!
//! A column's type comes from the schema where the schema knows it (`tick`, `index`, `robot`,
//! ... are whole numbers, `kind` is text, the rest are floats); an empty field makes a float
//! NaN (a whole-number column with an empty field is read as floats). A column the schema does
//! not know is read as floats if every field is a number or empty, else as text.

use std::path::Path;

use super::reader::{ReadError, Rows};
use super::schema::{self, ColumnType, Field};

/// The tables of a recording, by name (the file is `NAME.csv` or `NAME.parquet`), in the
/// order they are listed.
pub const TABLES: [&str; 5] = [
    schema::METRICS.name,
    schema::POSITIONS.name,
    schema::COMMANDS.name,
    schema::TIMINGS.name,
    schema::TELEMETRY.name,
];

/// One column's values.
#[derive(Debug, Clone, PartialEq)]
pub enum Column {
    Whole(Vec<i64>),
    /// NaN where the field was empty.
    Float(Vec<f64>),
    Text(Vec<String>),
}

impl Column {
    /// Number of values.
    pub fn len(&self) -> usize {
        match self {
            Self::Whole(v) => v.len(),
            Self::Float(v) => v.len(),
            Self::Text(v) => v.len(),
        }
    }

    /// No values.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// A table: named columns of equal length.
#[derive(Debug, Clone, PartialEq)]
pub struct Table {
    pub columns: Vec<(String, Column)>,
    /// Rows read.
    pub rows: usize,
    /// The file ended in a partial line (dropped).
    pub torn: bool,
}

impl Table {
    /// The column `name`.
    pub fn column(&self, name: &str) -> Option<&Column> {
        self.columns.iter().find(|(n, _)| n == name).map(|(_, c)| c)
    }
}

/// What a column is known to hold.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Kind {
    Whole,
    Float,
    Text,
    /// Not in the schema: floats unless a field is not a number.
    Unknown,
}

/// The type the schema gives column `name` (in the first table that has it).
fn kind_of(name: &str) -> Kind {
    let spec = schema::TABLES
        .iter()
        .flat_map(|t| t.columns)
        .find(|c| c.name == name);
    match spec.map(|c| c.ty) {
        Some(ColumnType::Whole) => Kind::Whole,
        Some(ColumnType::Float) => Kind::Float,
        Some(ColumnType::Text) => Kind::Text,
        None => Kind::Unknown,
    }
}

/// A column being filled row by row.
#[derive(Debug)]
struct Builder {
    kind: Kind,
    column: Column,
}

impl Builder {
    fn new(kind: Kind) -> Self {
        let column = match kind {
            Kind::Whole => Column::Whole(Vec::new()),
            Kind::Text => Column::Text(Vec::new()),
            Kind::Float | Kind::Unknown => Column::Float(Vec::new()),
        };
        Self { kind, column }
    }

    /// Appends one field; the reason when it is not of the column's type.
    fn push(&mut self, field: Field<'_>) -> Result<(), String> {
        match (&mut self.column, field) {
            (Column::Text(v), f) => v.push(field_text(f)),
            (Column::Whole(v), f) => {
                let whole = match f {
                    Field::Whole(x) => Some(x),
                    Field::Text(t) => t.parse::<i64>().ok(),
                    Field::Empty | Field::Float(_) => None,
                };
                if let Some(x) = whole {
                    v.push(x);
                    return Ok(());
                }
                if let Field::Text(t) = f {
                    t.parse::<f64>().map_err(|e| format!("{t:?}: {e}"))?;
                }
                // an empty (or fractional) field: the column holds floats
                let floats = v.iter().map(|x| *x as f64).collect();
                self.column = Column::Float(floats);
                return self.push(f);
            }
            (Column::Float(v), Field::Empty) => v.push(f64::NAN),
            (Column::Float(v), Field::Float(x)) => v.push(x),
            (Column::Float(v), Field::Whole(x)) => v.push(x as f64),
            (Column::Float(v), Field::Text(t)) => match t.parse::<f64>() {
                Ok(x) => v.push(x),
                Err(_) if self.kind == Kind::Unknown => {
                    let text = v.iter().map(|x| float_text(*x)).collect();
                    self.column = Column::Text(text);
                    return self.push(field);
                }
                Err(e) => return Err(format!("{t:?}: {e}")),
            },
        }
        Ok(())
    }
}

/// A field of a text column as text (empty for an empty field).
fn field_text(f: Field<'_>) -> String {
    match f {
        Field::Empty => String::new(),
        Field::Whole(x) => x.to_string(),
        Field::Float(x) => x.to_string(),
        Field::Text(t) => t.to_string(),
    }
}

/// A float of an unknown column as it was written (empty for NaN).
fn float_text(x: f64) -> String {
    if x.is_nan() {
        String::new()
    } else {
        x.to_string()
    }
}

/// Reads table `name` (see [`TABLES`]) of the recording in `dir`, from its Parquet or CSV
/// file; `None` when the recording has no such table (a headless recording has no commands).
pub fn read_table(dir: &Path, name: &str) -> Result<Option<Table>, ReadError> {
    let Some(spec) = schema::TABLES.into_iter().find(|t| t.name == name) else {
        return Ok(None);
    };
    let Some((path, _)) = spec.find(dir) else {
        return Ok(None);
    };
    let mut rows: Rows<()> = Rows::open(&path, &[])?;
    let names: Vec<String> = rows.header().to_vec();
    let mut builders: Vec<Builder> = names.iter().map(|n| Builder::new(kind_of(n))).collect();
    let mut count = 0;
    while let Some(record) = rows.next_record()? {
        let bad = builders.iter_mut().enumerate().find_map(|(i, b)| {
            b.push(record.get(i))
                .err()
                .map(|reason| format!("{}: {reason}", names[i]))
        });
        if let Some(reason) = bad {
            return Err(rows.error(reason));
        }
        count += 1;
    }
    Ok(Some(Table {
        columns: names
            .into_iter()
            .zip(builders.into_iter().map(|b| b.column))
            .collect(),
        rows: count,
        torn: rows.torn(),
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn columns_are_typed_by_the_schema_and_empty_fields_are_nan() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        std::fs::write(
            d.join("positions.csv"),
            "tick,t,kind,index,x_m,y_m,z_m,theta_rad,extra,note\n\
             0,0.0,agent,0,0.5,-0.25,,,1,a\n\
             0,0.0,robot,3,1.0,1.5,,0.1,2.5,7\n\
             5,0.05,ref,3,1",
        )
        .unwrap();
        let t = read_table(d, "positions").unwrap().unwrap();
        assert_eq!(t.rows, 2);
        assert!(t.torn);
        assert_eq!(t.column("tick"), Some(&Column::Whole(vec![0, 0])));
        assert_eq!(
            t.column("kind"),
            Some(&Column::Text(vec!["agent".into(), "robot".into()]))
        );
        let Some(Column::Float(theta)) = t.column("theta_rad") else {
            panic!("theta_rad is not floats")
        };
        assert!(theta[0].is_nan() && theta[1] == 0.1);
        // unknown columns: numbers as floats, anything else as text
        assert_eq!(t.column("extra"), Some(&Column::Float(vec![1.0, 2.5])));
        assert_eq!(
            t.column("note"),
            Some(&Column::Text(vec!["a".into(), "7".into()]))
        );
        assert!(read_table(d, "commands").unwrap().is_none());
    }

    #[test]
    fn a_whole_column_with_an_empty_field_is_floats_and_bad_values_name_line_and_column() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        let head = "tick,compute_us,latency_us,interval_us,skipped_periods\n";
        std::fs::write(
            d.join("timings.csv"),
            format!("{head}0,1.5,,,\n1,2.5,,,3\n"),
        )
        .unwrap();
        let t = read_table(d, "timings").unwrap().unwrap();
        let Some(Column::Float(s)) = t.column("skipped_periods") else {
            panic!("not floats")
        };
        assert!(s[0].is_nan() && s[1] == 3.0);
        std::fs::write(d.join("timings.csv"), format!("{head}0,1.5,,,\n1,x,,,3\n")).unwrap();
        let e = read_table(d, "timings").unwrap_err().to_string();
        assert!(e.contains("line 3: compute_us: \"x\""), "{e}");
    }
}
