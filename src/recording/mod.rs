//! Trial recordings, below both the station and headless trials: the schema of every file
//! ([`schema`], documented column by column in docs/recordings.md), the one writer and the one
//! reader (both through the `csv` crate), the typed events of the event logs ([`events`]),
//! `summary.json` ([`summary`]), `trial check` ([`check`]), the dashboard's replay
//! ([`replay`]), the tables as typed columns ([`table`]) and the PNG plots ([`plots`]).

pub mod check;
pub mod events;
pub(crate) mod parquet;
pub mod plots;
pub mod reader;
pub mod replay;
pub(crate) mod schema;
pub mod summary;
pub mod table;
pub(crate) mod writer;

pub use check::{check, RecordingCheck, TickRun, TimingSpread};
pub use events::{Event, EventLine};
pub use reader::{read_csv, read_events, read_jsonl, read_rows, At, Csv, ReadError, Rows};
pub use schema::{Field, RecordingFormat};
pub use summary::{Extremes, Percentiles, Summary};
pub use table::{read_table, Column, Table};
pub use writer::{Layout, RecordingWriter, WriteError};
