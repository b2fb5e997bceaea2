//! Recording tables as Parquet files: zstd pages through the `parquet` crate's low-level
//! column writer and reader (no arrow), one column per field of the table's row type.
//!
//! Writing ([`ParquetTable`]): rows are buffered per column and written as one row group once
//! [`GROUP_ROWS`] rows are buffered, or at a flush once the buffered rows have waited
//! [`GROUP_FLUSHES`] flushes (a minute of a 20 Hz station trial). After every row group the
//! footer of the row groups so far is written (a checkpoint): the file is a complete Parquet
//! file from its creation on, and a killed process leaves one that ends in a footer or in a
//! row group cut short after one. Finishing the table writes its last rows and the final
//! footer (with the page indexes) that every Parquet reader reads.
//!
//! Reading ([`ParquetRows`]): row group by row group into typed cells; a file that does not
//! end in a footer (its writer was killed) is read up to its last checkpoint and reported as
//! torn, like a CSV file's partial last line.

use std::collections::HashMap;
use std::fs::File;
use std::io::{self, BufReader, Read};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use bytes::Bytes;
use parquet::basic::{
    Compression, ConvertedType, Encoding, LogicalType, Repetition, Type as Physical, ZstdLevel,
};
use parquet::column::reader::{ColumnReader, ColumnReaderImpl};
use parquet::data_type::{ByteArray, ByteArrayType, DataType, DoubleType, Int64Type};
use parquet::errors::ParquetError;
use parquet::file::metadata::{
    FileMetaData, ParquetMetaData, ParquetMetaDataReader, ParquetMetaDataWriter,
};
use parquet::file::properties::{EnabledStatistics, WriterProperties};
use parquet::file::reader::{ChunkReader, FileReader, Length};
use parquet::file::serialized_reader::SerializedFileReader;
use parquet::file::writer::SerializedFileWriter;
use parquet::schema::types::{ColumnDescriptor, SchemaDescriptor, Type};

use super::reader::{At, ReadError};
use super::schema::{ColumnSpec, ColumnType, Field, Record, TableSpec};

/// A row group is written once this many rows are buffered (bounded memory: about 50 MB for
/// positions).
pub(crate) const GROUP_ROWS: usize = 1 << 19;
/// ... or at the flush that finds rows buffered for this many flushes (the station flushes
/// every tick, headless trials every 20 ticks): what a killed trial loses at most.
pub(crate) const GROUP_FLUSHES: u32 = 1200;
/// How far back from a torn file's end its last checkpoint is looked for (a row group and its
/// footer are far smaller).
const MAX_SCAN: u64 = 256 << 20;

/// The Parquet schema of `table`: each column required or optional, whole numbers as INT64,
/// floats as DOUBLE, text as UTF-8.
fn schema_of(table: &TableSpec) -> Result<Type, ParquetError> {
    let fields = table
        .columns
        .iter()
        .map(|c| {
            let repetition = if c.optional {
                Repetition::OPTIONAL
            } else {
                Repetition::REQUIRED
            };
            let builder = match c.ty {
                ColumnType::Whole => Type::primitive_type_builder(c.name, Physical::INT64),
                ColumnType::Float => Type::primitive_type_builder(c.name, Physical::DOUBLE),
                ColumnType::Text => Type::primitive_type_builder(c.name, Physical::BYTE_ARRAY)
                    .with_logical_type(Some(LogicalType::String)),
            };
            builder.with_repetition(repetition).build().map(Arc::new)
        })
        .collect::<Result<Vec<_>, _>>()?;
    Type::group_type_builder("schema")
        .with_fields(fields)
        .build()
}

/// zstd pages, statistics per column chunk (no page-level index in the checkpoints). Columns
/// that repeat values ([`ColumnSpec::repeats`]) are dictionary encoded; the others are not
/// (a dictionary of 10^6 distinct positions only costs time): whole numbers delta encoded
/// (agent indices count up), floats byte-stream-split (zstd then compresses each byte plane
/// of the doubles apart).
fn properties(table: &TableSpec) -> WriterProperties {
    let mut b = WriterProperties::builder()
        .set_compression(Compression::ZSTD(ZstdLevel::default()))
        .set_statistics_enabled(EnabledStatistics::Chunk);
    for c in table.columns {
        let encoding = match c.ty {
            ColumnType::Whole => Encoding::DELTA_BINARY_PACKED,
            ColumnType::Float => Encoding::BYTE_STREAM_SPLIT,
            ColumnType::Text => Encoding::PLAIN,
        };
        b = b
            .set_column_dictionary_enabled(c.name.into(), c.repeats)
            .set_column_encoding(c.name.into(), encoding);
    }
    b.build()
}

/// One column's buffered values.
#[derive(Debug)]
enum Values {
    Whole(Vec<i64>),
    Float(Vec<f64>),
    Text(Vec<ByteArray>),
}

/// A column being buffered: its values (the non-empty ones) and, for an optional column, one
/// definition level per row (1: a value, 0: empty).
#[derive(Debug)]
struct Buffer {
    spec: ColumnSpec,
    values: Values,
    levels: Vec<i16>,
}

impl Buffer {
    fn new(spec: ColumnSpec) -> Self {
        let values = match spec.ty {
            ColumnType::Whole => Values::Whole(Vec::new()),
            ColumnType::Float => Values::Float(Vec::new()),
            ColumnType::Text => Values::Text(Vec::new()),
        };
        Self {
            spec,
            values,
            levels: Vec::new(),
        }
    }

    fn push(&mut self, field: Field<'_>) -> io::Result<()> {
        match (&mut self.values, field) {
            (_, Field::Empty) if self.spec.optional => {
                self.levels.push(0);
                return Ok(());
            }
            (Values::Whole(v), Field::Whole(x)) => v.push(x),
            (Values::Float(v), Field::Float(x)) => v.push(x),
            (Values::Text(v), Field::Text(s)) => match v.last() {
                // the same text as the row before shares its bytes (kinds repeat)
                Some(last) if last.data() == s.as_bytes() => v.push(last.clone()),
                _ => v.push(ByteArray::from(s)),
            },
            (_, f) => {
                return Err(io::Error::other(format!(
                    "column {}: {f:?} does not fit a {:?} column",
                    self.spec.name, self.spec.ty
                )))
            }
        }
        if self.spec.optional {
            self.levels.push(1);
        }
        Ok(())
    }

    fn clear(&mut self) {
        match &mut self.values {
            Values::Whole(v) => v.clear(),
            Values::Float(v) => v.clear(),
            Values::Text(v) => v.clear(),
        }
        self.levels.clear();
    }
}

/// A table being written as a Parquet file.
pub(crate) struct ParquetTable {
    writer: SerializedFileWriter<File>,
    schema: Arc<SchemaDescriptor>,
    columns: Vec<Buffer>,
    /// Rows buffered, not yet in a row group.
    buffered: usize,
    /// [`GROUP_ROWS`] and [`GROUP_FLUSHES`] (smaller in tests).
    group_rows: usize,
    group_flushes: u32,
    /// Flushes since the first buffered row.
    waited: u32,
    finished: bool,
}

impl std::fmt::Debug for ParquetTable {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ParquetTable")
            .field("columns", &self.columns.len())
            .field("buffered", &self.buffered)
            .field("finished", &self.finished)
            .finish()
    }
}

impl ParquetTable {
    /// Creates the file at `path`: an empty table with its footer.
    pub fn create(path: &Path, table: &'static TableSpec) -> io::Result<Self> {
        let file = File::create(path)?;
        let root = Arc::new(schema_of(table)?);
        let writer = SerializedFileWriter::new(file, root.clone(), Arc::new(properties(table)))?;
        let mut t = Self {
            writer,
            schema: Arc::new(SchemaDescriptor::new(root)),
            columns: table.columns.iter().map(|c| Buffer::new(*c)).collect(),
            buffered: 0,
            group_rows: GROUP_ROWS,
            group_flushes: GROUP_FLUSHES,
            waited: 0,
            finished: false,
        };
        t.checkpoint()?;
        Ok(t)
    }

    /// The same table with row groups of `rows` rows or `flushes` flushes.
    #[cfg(test)]
    pub(crate) fn with_groups(mut self, rows: usize, flushes: u32) -> Self {
        (self.group_rows, self.group_flushes) = (rows, flushes);
        self
    }

    /// Buffers one row (a row group is written when [`GROUP_ROWS`] are buffered).
    pub fn push<R: Record>(&mut self, row: &R) -> io::Result<()> {
        for (i, b) in self.columns.iter_mut().enumerate() {
            b.push(row.field(i))?;
        }
        self.buffered += 1;
        if self.buffered >= self.group_rows {
            self.write_group()?;
            return self.checkpoint();
        }
        Ok(())
    }

    /// The end of a tick: rows that waited [`GROUP_FLUSHES`] flushes become a row group.
    pub fn flush(&mut self) -> io::Result<()> {
        if self.buffered == 0 {
            return Ok(());
        }
        self.waited += 1;
        if self.waited < self.group_flushes {
            return Ok(());
        }
        self.write_group()?;
        self.checkpoint()
    }

    /// Writes the buffered rows and the final footer; the table takes no more rows.
    pub fn finish(&mut self) -> io::Result<()> {
        if self.finished {
            return Ok(());
        }
        self.finished = true;
        if self.buffered > 0 {
            self.write_group()?;
        }
        self.writer.finish()?;
        Ok(())
    }

    fn write_group(&mut self) -> io::Result<()> {
        let mut group = self.writer.next_row_group()?;
        for b in &mut self.columns {
            let mut col = group
                .next_column()?
                .ok_or_else(|| io::Error::other("the schema has fewer columns than the table"))?;
            let levels = b.spec.optional.then_some(&b.levels[..]);
            match &b.values {
                Values::Whole(v) => col.typed::<Int64Type>().write_batch(v, levels, None),
                Values::Float(v) => col.typed::<DoubleType>().write_batch(v, levels, None),
                Values::Text(v) => col.typed::<ByteArrayType>().write_batch(v, levels, None),
            }?;
            col.close()?;
            b.clear();
        }
        group.close()?;
        self.buffered = 0;
        self.waited = 0;
        Ok(())
    }

    /// Writes the footer of the row groups written so far (left in place, unreferenced, once
    /// more row groups follow) and flushes the file.
    fn checkpoint(&mut self) -> io::Result<()> {
        let groups = self.writer.flushed_row_groups().to_vec();
        let rows = groups.iter().map(|g| g.num_rows()).sum();
        let created_by = self.writer.properties().created_by().to_string();
        let file = FileMetaData::new(1, rows, Some(created_by), None, self.schema.clone(), None);
        let mut footer = Vec::new();
        ParquetMetaDataWriter::new(&mut footer, &ParquetMetaData::new(file, groups)).finish()?;
        self.writer.write_all(&footer)?;
        self.writer.flush()
    }
}

impl Drop for ParquetTable {
    /// A table dropped unfinished (an error path) is finished as far as it can be.
    fn drop(&mut self) {
        let _ = self.finish();
    }
}

/// The first `len` bytes of a file, read by position (parquet's reader asks for byte ranges
/// and streams; neither moves a shared file offset).
#[derive(Debug, Clone)]
struct Prefix {
    file: Arc<File>,
    len: u64,
}

/// A stream over `[pos, end)` of a file.
#[derive(Debug)]
struct Span {
    file: Arc<File>,
    pos: u64,
    end: u64,
}

impl Read for Span {
    fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        let n = buf.len().min(self.end.saturating_sub(self.pos) as usize);
        if n == 0 {
            return Ok(0);
        }
        let got = read_at(&self.file, &mut buf[..n], self.pos)?;
        self.pos += got as u64;
        Ok(got)
    }
}

#[cfg(unix)]
fn read_at(file: &File, buf: &mut [u8], pos: u64) -> io::Result<usize> {
    std::os::unix::fs::FileExt::read_at(file, buf, pos)
}

#[cfg(windows)]
fn read_at(file: &File, buf: &mut [u8], pos: u64) -> io::Result<usize> {
    std::os::windows::fs::FileExt::seek_read(file, buf, pos)
}

impl Length for Prefix {
    fn len(&self) -> u64 {
        self.len
    }
}

impl ChunkReader for Prefix {
    type T = BufReader<Span>;

    fn get_read(&self, start: u64) -> Result<Self::T, ParquetError> {
        Ok(BufReader::new(Span {
            file: self.file.clone(),
            pos: start,
            end: self.len,
        }))
    }

    fn get_bytes(&self, start: u64, length: usize) -> Result<Bytes, ParquetError> {
        if start.saturating_add(length as u64) > self.len {
            return Err(ParquetError::EOF(format!(
                "{length} bytes at {start} are past the end ({})",
                self.len
            )));
        }
        let mut buf = vec![0; length];
        let mut span = Span {
            file: self.file.clone(),
            pos: start,
            end: self.len,
        };
        span.read_exact(&mut buf)?;
        Ok(buf.into())
    }
}

/// The end of the last checkpoint of a file whose own end is not a footer: the last
/// `PAR1` (within [`MAX_SCAN`] of the end) that closes a footer whose row groups lie before
/// it. `None`: there is none.
fn last_checkpoint(file: &Arc<File>, len: u64) -> io::Result<Option<u64>> {
    const BLOCK: u64 = 1 << 20;
    let floor = len.saturating_sub(MAX_SCAN);
    let mut hi = len;
    while hi > floor.max(4) {
        let lo = hi.saturating_sub(BLOCK).max(floor);
        // 3 bytes past the block: a magic across the boundary is found in this block
        let end = (hi + 3).min(len);
        let mut block = vec![0; (end - lo) as usize];
        Span {
            file: file.clone(),
            pos: lo,
            end,
        }
        .read_exact(&mut block)?;
        for i in (0..block.len().saturating_sub(3)).rev() {
            let at = lo + i as u64 + 4;
            if &block[i..i + 4] == b"PAR1" && at < len && at >= 12 && footer_ends_at(file, at) {
                return Ok(Some(at));
            }
        }
        hi = lo;
    }
    Ok(None)
}

/// Whether the file up to `end` is a Parquet file whose row groups lie before its footer.
fn footer_ends_at(file: &Arc<File>, end: u64) -> bool {
    let mut tail = [0u8; 8];
    if read_at(file, &mut tail, end - 8).ok() != Some(8) {
        return false;
    }
    let footer = u64::from(u32::from_le_bytes([tail[0], tail[1], tail[2], tail[3]]));
    let Some(footer_start) = (end - 8).checked_sub(footer).filter(|s| *s >= 4) else {
        return false;
    };
    let prefix = Prefix {
        file: file.clone(),
        len: end,
    };
    let Ok(meta) = ParquetMetaDataReader::new().parse_and_finish(&prefix) else {
        return false;
    };
    meta.row_groups().iter().all(|g| {
        g.columns().iter().all(|c| {
            let (start, len) = c.byte_range();
            start >= 4 && start.saturating_add(len) <= footer_start
        })
    })
}

/// One column of a row group: a value (or `None`: empty) per row.
#[derive(Debug)]
enum Cells {
    Whole(Vec<Option<i64>>),
    Float(Vec<Option<f64>>),
    /// Codes into the distinct texts of the column.
    Text(Vec<Option<u32>>, Vec<String>),
}

impl Cells {
    fn get(&self, row: usize) -> Field<'_> {
        match self {
            Cells::Whole(v) => v[row].map_or(Field::Empty, Field::Whole),
            Cells::Float(v) => v[row].map_or(Field::Empty, Field::Float),
            Cells::Text(codes, texts) => {
                codes[row].map_or(Field::Empty, |c| Field::Text(&texts[c as usize]))
            }
        }
    }
}

/// A Parquet table read row by row.
pub(crate) struct ParquetRows {
    reader: SerializedFileReader<Prefix>,
    path: PathBuf,
    header: Vec<String>,
    /// The next row group to read.
    group: usize,
    cells: Vec<Cells>,
    /// Rows in the loaded group, and the next row of it.
    group_rows: usize,
    next: usize,
    /// Rows handed out.
    read: u64,
    torn: bool,
}

impl std::fmt::Debug for ParquetRows {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ParquetRows")
            .field("path", &self.path)
            .field("group", &self.group)
            .field("read", &self.read)
            .field("torn", &self.torn)
            .finish()
    }
}

impl ParquetRows {
    /// Opens the table at `path` (its last checkpoint if its end is not a footer).
    pub fn open(path: &Path) -> Result<Self, ReadError> {
        let io = |reason: String| ReadError::Io {
            path: path.into(),
            reason,
        };
        let file = Arc::new(File::open(path).map_err(|e| io(e.to_string()))?);
        let len = file.metadata().map_err(|e| io(e.to_string()))?.len();
        let whole = Prefix {
            file: file.clone(),
            len,
        };
        let (reader, torn) = match SerializedFileReader::new(whole) {
            Ok(r) => (r, false),
            Err(e) => match last_checkpoint(&file, len).map_err(|e| io(e.to_string()))? {
                Some(end) => {
                    let prefix = Prefix { file, len: end };
                    let r = SerializedFileReader::new(prefix).map_err(|e| io(e.to_string()))?;
                    (r, true)
                }
                None => return Err(io(format!("not a readable Parquet file ({e})"))),
            },
        };
        let schema = reader.metadata().file_metadata().schema_descr();
        let header = schema
            .columns()
            .iter()
            .map(|c| {
                if c.max_rep_level() > 0 {
                    return Err(io(format!("column {} is repeated", c.name())));
                }
                Ok(c.name().to_string())
            })
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Self {
            reader,
            path: path.into(),
            header,
            group: 0,
            cells: Vec::new(),
            group_rows: 0,
            next: 0,
            read: 0,
            torn,
        })
    }

    /// The column names.
    pub fn header(&self) -> &[String] {
        &self.header
    }

    /// The file did not end in a footer: rows after its last checkpoint were dropped.
    pub fn torn(&self) -> bool {
        self.torn
    }

    /// The row handed out last, counting from 1.
    pub fn at(&self) -> At {
        At::Row(self.read)
    }

    /// Moves to the next row; `false` at the end.
    pub fn advance(&mut self) -> Result<bool, ReadError> {
        while self.next >= self.group_rows {
            if self.group >= self.reader.num_row_groups() {
                return Ok(false);
            }
            self.load_group()?;
        }
        self.next += 1;
        self.read += 1;
        Ok(true)
    }

    /// Field `column` of the current row.
    pub fn field(&self, column: usize) -> Field<'_> {
        self.cells
            .get(column)
            .map_or(Field::Empty, |c| c.get(self.next - 1))
    }

    fn load_group(&mut self) -> Result<(), ReadError> {
        let bad = |reason: String| ReadError::Row {
            path: self.path.clone(),
            at: At::Row(self.read + 1),
            reason,
        };
        let group = self
            .reader
            .get_row_group(self.group)
            .map_err(|e| bad(e.to_string()))?;
        let rows = group.metadata().num_rows().max(0) as usize;
        let mut cells = Vec::with_capacity(self.header.len());
        for (j, name) in self.header.iter().enumerate() {
            let descr = group.metadata().column(j).column_descr_ptr();
            let reader = group
                .get_column_reader(j)
                .map_err(|e| bad(format!("{name}: {e}")))?;
            cells.push(read_cells(reader, rows, &descr).map_err(|e| bad(format!("{name}: {e}")))?);
        }
        self.cells = cells;
        self.group += 1;
        self.group_rows = rows;
        self.next = 0;
        Ok(())
    }
}

/// The `rows` values of one column chunk, `None` where empty.
fn read_values<T: DataType>(
    mut r: ColumnReaderImpl<T>,
    rows: usize,
    optional: bool,
) -> Result<Vec<Option<T::T>>, ParquetError> {
    let (mut values, mut levels) = (Vec::with_capacity(rows), Vec::with_capacity(rows));
    let mut got = 0;
    while got < rows {
        let def = optional.then_some(&mut levels);
        let (records, _, _) = r.read_records(rows - got, def, None, &mut values)?;
        if records == 0 {
            return Err(ParquetError::EOF(format!("{got} of {rows} rows")));
        }
        got += records;
    }
    if !optional {
        return Ok(values.into_iter().map(Some).collect());
    }
    let mut values = values.into_iter();
    Ok(levels
        .iter()
        .map(|l| if *l > 0 { values.next() } else { None })
        .collect())
}

/// Whether an INT32 column holds unsigned numbers.
fn unsigned(descr: &ColumnDescriptor) -> bool {
    matches!(descr.logical_type_ref(), Some(LogicalType::Integer(i)) if !i.is_signed)
        || matches!(
            descr.converted_type(),
            ConvertedType::UINT_8 | ConvertedType::UINT_16 | ConvertedType::UINT_32
        )
}

/// One column chunk as cells: integers and booleans as whole numbers, floats, UTF-8 text.
fn read_cells(
    reader: ColumnReader,
    rows: usize,
    descr: &ColumnDescriptor,
) -> Result<Cells, String> {
    let optional = descr.max_def_level() > 0;
    let e = |e: ParquetError| e.to_string();
    let whole = |v: Vec<Option<i64>>| Cells::Whole(v);
    Ok(match reader {
        ColumnReader::Int64ColumnReader(r) => whole(read_values(r, rows, optional).map_err(e)?),
        ColumnReader::Int32ColumnReader(r) => {
            let u = unsigned(descr);
            let v = read_values(r, rows, optional).map_err(e)?;
            let widen = |x: i32| if u { i64::from(x as u32) } else { i64::from(x) };
            whole(v.into_iter().map(|x| x.map(widen)).collect())
        }
        ColumnReader::BoolColumnReader(r) => {
            let v = read_values(r, rows, optional).map_err(e)?;
            whole(v.into_iter().map(|x| x.map(i64::from)).collect())
        }
        ColumnReader::DoubleColumnReader(r) => {
            Cells::Float(read_values(r, rows, optional).map_err(e)?)
        }
        ColumnReader::FloatColumnReader(r) => {
            let v = read_values(r, rows, optional).map_err(e)?;
            Cells::Float(v.into_iter().map(|x| x.map(f64::from)).collect())
        }
        ColumnReader::ByteArrayColumnReader(r) => {
            let v = read_values(r, rows, optional).map_err(e)?;
            texts(v)?
        }
        _ => return Err(format!("unsupported type {}", descr.physical_type())),
    })
}

/// Byte arrays as codes into their distinct UTF-8 texts.
fn texts(values: Vec<Option<ByteArray>>) -> Result<Cells, String> {
    let mut distinct: Vec<String> = Vec::new();
    let mut index: HashMap<Vec<u8>, u32> = HashMap::new();
    let mut codes = Vec::with_capacity(values.len());
    for v in values {
        let Some(b) = v else {
            codes.push(None);
            continue;
        };
        let code = match index.get(b.data()) {
            Some(c) => *c,
            None => {
                let s = std::str::from_utf8(b.data()).map_err(|e| format!("not UTF-8: {e}"))?;
                distinct.push(s.to_string());
                let c = distinct.len() as u32 - 1;
                index.insert(b.data().to_vec(), c);
                c
            }
        };
        codes.push(Some(code));
    }
    Ok(Cells::Text(codes, distinct))
}

#[cfg(test)]
#[path = "parquet_tests.rs"]
mod tests;
