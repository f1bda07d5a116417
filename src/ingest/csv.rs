//! The CSV session reader: one pass over the bytes, in fixed-size chunks, straight into the
//! step accumulators.
//!
//! The hot loop works on a region of whole lines that always ends with `\n`. That terminator is
//! a sentinel: a scan for a field's end can never run off the region, so no field needs a
//! separate search for its comma before it is parsed. Numbers of the common shape are converted
//! by [`number::parse_common`], which says where the number ended; only when the byte there is
//! not the field's end does the (cold) slow path take the whole field. Rows in the column order
//! gyrocal writes are read by straight-line code; other orders dispatch on each column's role.
//! Nothing is allocated per row, no line is validated as UTF-8 (only a field that has to be read
//! as text and is not ASCII is), a rate field that repeats the previous row's text is not
//! converted again, and the step map is only consulted when the (axis, rate) of a row differs
//! from the previous row's. Each region is split over the available cores at step boundaries,
//! with exactly the accumulators of one pass (`StepSink::rows_in_parts`).

use super::Collected;
use super::decompress::Source;
use super::error::{IngestError, cut, excerpt};
use super::number::{self, NumberError};
use super::table::StepTable;
use crate::calib::axis::Axis;
use crate::calib::sample::Sample;
use memchr::{memchr, memchr2, memrchr};
use std::io::Read;

/// Bytes read from the source at a time.
const CHUNK: usize = 512 * 1024;
/// Smallest piece of a region of rows that is split again between two threads: below it,
/// starting a thread costs more than the half it would parse (some 20-50 us against ~150 us for
/// 64 KiB).
const PARALLEL_MIN: usize = 128 * 1024;
/// A line may be at most this long; past it the input is not a session and buffering it whole
/// would let one line take unbounded memory.
pub const MAX_LINE: usize = 1 << 20;
const BOM: &[u8] = b"\xef\xbb\xbf";
/// Longest list of header names quoted in a message.
const HEADER_EXCERPT_CHARS: usize = 200;

/// Slots of the numeric fields of a row.
const RATE: usize = 0;
const GX: usize = 1;
const GY: usize = 2;
const GZ: usize = 3;
const TIME: usize = 4;
const TEMPERATURE: usize = 5;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Role {
    Ignore,
    Axis,
    Value(usize),
}

/// The columns gyrocal reads: header name, role, required.
const COLUMNS: [(&str, Role, bool); 7] = [
    ("axis", Role::Axis, true),
    ("rate_dps", Role::Value(RATE), true),
    ("gx", Role::Value(GX), true),
    ("gy", Role::Value(GY), true),
    ("gz", Role::Value(GZ), true),
    ("t_s", Role::Value(TIME), false),
    ("temp_c", Role::Value(TEMPERATURE), false),
];

/// What the header says about each field of a row.
#[derive(Debug)]
struct Layout {
    /// Roles of the fields up to the last one read; later fields are never looked at.
    roles: Vec<Role>,
    /// Header names of those fields, as written (trimmed), for messages.
    names: Vec<String>,
    has_time: bool,
    has_temperature: bool,
    /// Rows laid out as gyrocal writes them are read by straight-line code rather than by
    /// dispatching on each field's role.
    shape: Shape,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Shape {
    /// `axis,rate_dps,gx,gy,gz`, then the given optional columns, then nothing read.
    Standard(Tail),
    /// Anything else.
    Other,
}

/// Known at compile time in each arm, so that the value of `t_s`, which is only checked,
/// is never computed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Tail {
    None,
    Time,
    Temperature,
    TimeTemperature,
    TemperatureTime,
}

/// A header name without surrounding whitespace and optional double quotes.
fn header_name(field: &[u8]) -> &[u8] {
    let field = field.trim_ascii();
    let field = match field {
        [b'"', inner @ .., b'"'] => inner,
        _ => field,
    };
    field.trim_ascii()
}

fn describe_header(names: &[String]) -> String {
    let list = names
        .iter()
        .map(|n| format!("{n:?}"))
        .collect::<Vec<_>>()
        .join(", ");
    cut(&list, HEADER_EXCERPT_CHARS)
}

impl Layout {
    fn from_header(line: &[u8], line_no: u64) -> Result<Layout, IngestError> {
        let names: Vec<String> = line
            .split(|&b| b == b',')
            .map(|f| String::from_utf8_lossy(header_name(f)).into_owned())
            .collect();
        let mut roles = vec![Role::Ignore; names.len()];
        let mut position: [Option<usize>; COLUMNS.len()] = [None; COLUMNS.len()];
        for (i, name) in names.iter().enumerate() {
            let Some(k) = COLUMNS
                .iter()
                .position(|(column, _, _)| name.eq_ignore_ascii_case(column))
            else {
                continue;
            };
            if let Some(first) = position[k] {
                return Err(IngestError::DuplicateColumn {
                    line: line_no,
                    column: i as u64 + 1,
                    name: name.clone(),
                    first: first as u64 + 1,
                });
            }
            position[k] = Some(i);
            roles[i] = COLUMNS[k].1;
        }
        if let Some(k) = (0..COLUMNS.len()).find(|&k| COLUMNS[k].2 && position[k].is_none()) {
            return Err(IngestError::MissingColumn {
                line: line_no,
                missing: COLUMNS[k].0,
                found: describe_header(&names),
            });
        }
        let used = roles
            .iter()
            .rposition(|r| *r != Role::Ignore)
            .map_or(0, |i| i + 1);
        roles.truncate(used);
        let mut names = names;
        names.truncate(used);
        const FIRST: [Role; 5] = [
            Role::Axis,
            Role::Value(RATE),
            Role::Value(GX),
            Role::Value(GY),
            Role::Value(GZ),
        ];
        const TIME_COLUMN: Role = Role::Value(TIME);
        const TEMPERATURE_COLUMN: Role = Role::Value(TEMPERATURE);
        let shape = match roles.split_at_checked(5) {
            Some((first, tail)) if first == FIRST => match tail {
                [] => Shape::Standard(Tail::None),
                [TIME_COLUMN] => Shape::Standard(Tail::Time),
                [TEMPERATURE_COLUMN] => Shape::Standard(Tail::Temperature),
                [TIME_COLUMN, TEMPERATURE_COLUMN] => Shape::Standard(Tail::TimeTemperature),
                [TEMPERATURE_COLUMN, TIME_COLUMN] => Shape::Standard(Tail::TemperatureTime),
                _ => Shape::Other,
            },
            _ => Shape::Other,
        };
        Ok(Layout {
            roles,
            names,
            has_time: position[5].is_some(),
            has_temperature: position[6].is_some(),
            shape,
        })
    }
}

/// The end of the field starting at `p`: the index of its `,` or `\n`, or of the `\r` of a
/// `\r\n`.
#[inline]
fn field_end(s: &[u8], p: usize) -> usize {
    let e = p + memchr2(b',', b'\n', &s[p..]).expect("region ends with a newline");
    if s[e] == b'\n' && e > p && s[e - 1] == b'\r' {
        e - 1
    } else {
        e
    }
}

/// Whether a field that ended at `e` really ended there.
#[inline(always)]
fn is_terminator(s: &[u8], e: usize) -> bool {
    match s[e] {
        b',' | b'\n' => true,
        b'\r' => s[e + 1] == b'\n',
        _ => false,
    }
}

/// Where the next line starts, after the last field read, which ended at `end`.
#[inline(always)]
fn after_last(s: &[u8], end: usize) -> usize {
    match s[end] {
        b',' => next_line(s, end + 1),
        b'\r' => end + 2,
        _ => end + 1,
    }
}

#[inline]
fn next_line(s: &[u8], p: usize) -> usize {
    p + memchr(b'\n', &s[p..]).expect("region ends with a newline") + 1
}

/// Where the parser delivers each accepted row: the step accumulators of a session, or a
/// consumer of the individual samples.
trait RowSink: Sized {
    /// Whether `accept` reads `values[TIME]`: the step accumulators do not, so the row loop
    /// checks `t_s` but does not convert it for them.
    const WANTS_TIME: bool;

    /// One data row: `values` indexed by `RATE`, `GX`, `GY`, `GZ`, `TIME`, `TEMPERATURE` (the last
    /// two meaningful when the layout has them).
    fn accept(
        &mut self,
        line: u64,
        axis: Axis,
        values: &[f64; 6],
        layout: &Layout,
    ) -> Result<(), IngestError>;

    /// Reads the rows of `s` from `p` into `parser`'s sink, with the result of reading them one
    /// after the other in file order.
    fn rows_of(
        parser: &mut Parser<Self>,
        s: &[u8],
        p: usize,
        layout: &Layout,
    ) -> Result<(), IngestError> {
        parser.rows(s, p, layout)
    }
}

/// How a sink reads `s[p..]` in `parts` pieces ([`StepSink::rows_in_parts`],
/// [`ColumnSink::rows_in_parts`]).
type ReadInParts<S> = fn(&mut Parser<S>, &[u8], usize, &Layout, usize) -> Result<(), IngestError>;

/// Reads `s[p..split]` into `parser` on this thread, in `earlier_parts` pieces, and
/// `s[split..]` into `later` (counting its lines from the split) on the other core, in
/// `later_parts`, both by `read`. An error of the earlier piece is the first of one pass and is
/// returned; `Ok(false)` when only the later piece failed, whose rest the caller then reads
/// again in order, for the error of one pass.
fn read_both_pieces<S: RowSink + Send>(
    parser: &mut Parser<S>,
    later: &mut Parser<S>,
    s: &[u8],
    (p, split, earlier_parts, later_parts): (usize, usize, usize, usize),
    layout: &Layout,
    read: ReadInParts<S>,
) -> Result<bool, IngestError> {
    let (earlier, later_result) = std::thread::scope(|scope| {
        let handle = crate::threads::spawn_elsewhere(scope, || {
            read(later, &s[split..], 0, layout, later_parts)
        });
        let earlier = read(parser, &s[..split], p, layout, earlier_parts);
        let later = handle
            .join()
            .unwrap_or_else(|panic| std::panic::resume_unwind(panic));
        (earlier, later)
    });
    earlier?;
    Ok(later_result.is_ok())
}

/// Pools rows into per-step accumulators.
struct StepSink {
    table: StepTable,
    last_axis: Axis,
    /// NaN bits never match a rate (rates are finite), so the first row always looks up.
    last_rate_bits: u64,
    last_slot: usize,
}

impl Default for StepSink {
    fn default() -> Self {
        StepSink {
            table: StepTable::default(),
            last_axis: Axis::X,
            last_rate_bits: f64::NAN.to_bits(),
            last_slot: 0,
        }
    }
}

impl RowSink for StepSink {
    const WANTS_TIME: bool = false;

    #[inline(always)]
    fn accept(
        &mut self,
        line: u64,
        axis: Axis,
        values: &[f64; 6],
        layout: &Layout,
    ) -> Result<(), IngestError> {
        let rate_bits = values[RATE].to_bits();
        if axis != self.last_axis || rate_bits != self.last_rate_bits {
            self.last_slot = self.table.slot(axis, values[RATE], line)?;
            self.last_axis = axis;
            self.last_rate_bits = rate_bits;
        }
        let accumulator = self.table.accumulator(self.last_slot);
        accumulator.push([values[GX], values[GY], values[GZ]]);
        if layout.has_temperature {
            accumulator.push_temperature(values[TEMPERATURE]);
        }
        Ok(())
    }

    fn rows_of(
        parser: &mut Parser<Self>,
        s: &[u8],
        p: usize,
        layout: &Layout,
    ) -> Result<(), IngestError> {
        StepSink::rows_in_parts(parser, s, p, layout, cores())
    }
}

/// Whether the CPU runs the x86-64-v3 copy of the row loop (`Parser::rows_v3`). The standard
/// library caches the answer, so this costs a load and a test.
#[cfg(target_arch = "x86_64")]
#[inline]
fn v3_available() -> bool {
    std::is_x86_feature_detected!("avx2")
        && std::is_x86_feature_detected!("bmi1")
        && std::is_x86_feature_detected!("bmi2")
        && std::is_x86_feature_detected!("lzcnt")
        && std::is_x86_feature_detected!("popcnt")
}

/// The cores there are to parse on.
fn cores() -> usize {
    static CORES: std::sync::OnceLock<usize> = std::sync::OnceLock::new();
    *CORES.get_or_init(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
}

/// The line start nearest to the line start `at` (after `lo`) where, as the text of the rows
/// shows, a step begins: the first two fields (axis and rate, in the standard layouts) of the
/// line there differ from those of the line before. Splitting there cuts no step, so no row is
/// read twice and the two parts are about equal. A line at `at` that does not start with two
/// fields ends the search; the split stays exact wherever it falls, this only makes the common
/// case cheap.
fn step_start_near(s: &[u8], lo: usize, at: usize) -> usize {
    let key_len = |at: usize| {
        let first = memchr2(b',', b'\n', &s[at..])? + at;
        if s[first] != b',' {
            return None;
        }
        let second = memchr2(b',', b'\n', &s[first + 1..])? + first + 1;
        (s[second] == b',').then_some(second + 1 - at)
    };
    let Some(len) = key_len(at) else {
        return at;
    };
    let key = &s[at..at + len];
    let mut after = next_line(s, at);
    while after < s.len() && s[after..].starts_with(key) {
        after = next_line(s, after);
    }
    let mut before = at;
    while before > lo {
        let previous = memrchr(b'\n', &s[lo..before - 1]).map_or(lo, |i| lo + i + 1);
        if !s[previous..].starts_with(key) {
            break;
        }
        before = previous;
    }
    if before > lo && at - before <= after - at {
        before
    } else {
        after
    }
}

impl StepSink {
    /// Reads `s[p..]` in `parts` pieces on as many threads, with exactly the accumulators of one
    /// pass: split in two (the earlier piece gets `parts / 2` of the parts and is itself split
    /// the same way, as is the later one), each split exact by the rules below.
    ///
    /// A step's accumulator is a running (Welford) update, so its bits depend on the order of its
    /// rows; pooling two partial accumulators would change the means in the last bit. So no step
    /// is split. The later piece starts where a new step begins near the middle (as the text of
    /// the rows says, [`step_start_near`]) and is read on its own. A step of it that this parser
    /// has not seen was read from its first row in file order, so it is moved over as it is.
    /// If its first step is one this parser has seen (the split fell inside a step after all),
    /// that entry is thrown away and read instead by this parser, up to the line where the later
    /// piece's second step begins. When that does not hold (that step appears again further
    /// on, another step of the later piece was already seen here, or the later piece has an
    /// error), the rest is read here, in order: the result of one pass, at the time of one pass.
    fn rows_in_parts(
        parser: &mut Parser<StepSink>,
        s: &[u8],
        p: usize,
        layout: &Layout,
        parts: usize,
    ) -> Result<(), IngestError> {
        if parts < 2 || s.len() - p < PARALLEL_MIN {
            return parser.rows(s, p, layout);
        }
        let earlier_parts = parts / 2;
        let later_parts = parts - earlier_parts;
        let middle = next_line(s, p + (s.len() - p) / parts * earlier_parts);
        let split = match layout.shape {
            Shape::Standard(_) if middle < s.len() => step_start_near(s, p, middle),
            _ => middle,
        };
        if split >= s.len() {
            return parser.rows(s, p, layout);
        }
        // The later parser counts its lines from the split, so that it starts at once; once this
        // one has read up to the split, its line count is where they begin.
        let mut later = Parser::new(StepSink::default());
        later.header_line = parser.header_line;
        let pieces = (p, split, earlier_parts, later_parts);
        if !read_both_pieces(
            parser,
            &mut later,
            s,
            pieces,
            layout,
            StepSink::rows_in_parts,
        )? {
            return parser.rows(&s[split..], 0, layout);
        }
        let lines_before = parser.line;
        let split_line = lines_before + 1;
        let rows_after = later.rows;
        let end_line = lines_before + later.line;
        let mut entries = later.sink.table.into_entries();
        for entry in &mut entries {
            entry.first_line += lines_before;
        }
        let Some(first) = entries.first() else {
            return parser.rows(&s[split..], 0, layout);
        };
        let mut rows_moved = rows_after;
        if parser.sink.table.contains(first.axis, first.rate_dps) {
            // The split fell inside a step: this parser reads on to the line where the later
            // piece's second step begins (those lines hold the rest of the step, and perhaps
            // comments), in order.
            let straddling = entries.remove(0);
            let boundary = match entries.first() {
                None => s.len(),
                Some(second) => {
                    let mut q = split;
                    for _ in split_line..second.first_line {
                        q = next_line(s, q);
                    }
                    q
                }
            };
            let rows_before = parser.rows;
            parser.rows(&s[..boundary], split, layout)?;
            if straddling.accumulator.count() != parser.rows - rows_before {
                // The straddling step appears again further on: the rest is read here.
                return parser.rows(s, boundary, layout);
            }
            rows_moved -= straddling.accumulator.count();
            if entries
                .iter()
                .any(|e| parser.sink.table.contains(e.axis, e.rate_dps))
            {
                return parser.rows(s, boundary, layout);
            }
        } else if entries
            .iter()
            .any(|e| parser.sink.table.contains(e.axis, e.rate_dps))
        {
            // A later step was seen before: the rest is read here, in order.
            return parser.rows(s, split, layout);
        }
        for entry in entries {
            parser.sink.table.insert_new(entry)?;
        }
        // The cached slot is of a step before the split; the next row follows the later
        // piece's last.
        parser.sink.last_rate_bits = f64::NAN.to_bits();
        parser.rows += rows_moved;
        parser.line = end_line;
        Ok(())
    }
}

/// Hands each row to a consumer as a [`Sample`].
pub(crate) struct SampleSink<F>(F);

impl<F: FnMut(Sample) -> std::io::Result<()>> RowSink for SampleSink<F> {
    const WANTS_TIME: bool = true;

    #[inline]
    fn accept(
        &mut self,
        _line: u64,
        axis: Axis,
        values: &[f64; 6],
        layout: &Layout,
    ) -> Result<(), IngestError> {
        (self.0)(Sample {
            axis,
            rate_dps: values[RATE],
            gyro: [values[GX], values[GY], values[GZ]],
            t_s: layout.has_time.then_some(values[TIME]),
            temp_c: layout.has_temperature.then_some(values[TEMPERATURE]),
        })
        .map_err(IngestError::Consumer)
    }
}

/// The columns of a static record, every row in file order: its time stamp (NaN without a `t_s`
/// column) and outputs, for the noise analysis (`calib::noise`).
#[derive(Debug, Default)]
pub(crate) struct ColumnSink {
    pub t_s: Vec<f64>,
    pub gyro: [Vec<f64>; 3],
    /// The first row whose commanded rate is not 0, as (row, rate).
    pub moving: Option<(usize, f64)>,
    /// Where rows stop being on consecutive lines (comments, blank lines): `(row, line)`, the
    /// row's line; a row's line is that of the last entry at or before it plus the rows between.
    pub jumps: Vec<(usize, u64)>,
    pub max_rows: usize,
}

impl ColumnSink {
    fn new(max_rows: usize) -> Self {
        ColumnSink {
            max_rows,
            ..ColumnSink::default()
        }
    }

    /// The 1-based line of row `row`.
    pub fn line_of(&self, row: usize) -> u64 {
        let at = self.jumps.partition_point(|&(r, _)| r <= row);
        let (first_row, first_line) = self.jumps[at - 1];
        first_line + (row - first_row) as u64
    }

    /// Appends the rows of `later`, read from the line after `lines_before`.
    fn append(&mut self, later: ColumnSink, lines_before: u64) -> Result<(), IngestError> {
        let rows_before = self.t_s.len();
        if rows_before + later.t_s.len() > self.max_rows {
            let row = self.max_rows - rows_before;
            return Err(IngestError::TooManyRows {
                line: lines_before + later.line_of(row),
                max: self.max_rows,
            });
        }
        if self.moving.is_none() {
            self.moving = later.moving.map(|(row, rate)| (row + rows_before, rate));
        }
        self.t_s.extend_from_slice(&later.t_s);
        for (mine, theirs) in self.gyro.iter_mut().zip(&later.gyro) {
            mine.extend_from_slice(theirs);
        }
        for (row, line) in later.jumps {
            let (row, line) = (row + rows_before, line + lines_before);
            if self.jumps.is_empty() || self.line_of(row - 1) + 1 != line {
                self.jumps.push((row, line));
            }
        }
        Ok(())
    }

    /// Reads `s[p..]` in `parts` pieces on as many threads, split at line starts: the rows of
    /// each piece are appended in order, so the columns are those of one pass. A piece with an
    /// error is read again in order by this parser, for the first error of one pass.
    fn rows_in_parts(
        parser: &mut Parser<ColumnSink>,
        s: &[u8],
        p: usize,
        layout: &Layout,
        parts: usize,
    ) -> Result<(), IngestError> {
        if parts < 2 || s.len() - p < PARALLEL_MIN {
            return parser.rows(s, p, layout);
        }
        let earlier_parts = parts / 2;
        let split = next_line(s, p + (s.len() - p) / parts * earlier_parts);
        if split >= s.len() {
            return parser.rows(s, p, layout);
        }
        let mut later = Parser::new(ColumnSink::new(parser.sink.max_rows));
        later.header_line = parser.header_line;
        let pieces = (p, split, earlier_parts, parts - earlier_parts);
        if !read_both_pieces(
            parser,
            &mut later,
            s,
            pieces,
            layout,
            ColumnSink::rows_in_parts,
        )? {
            return parser.rows(&s[split..], 0, layout);
        }
        let lines_before = parser.line;
        parser.rows += later.rows;
        parser.line = lines_before + later.line;
        parser.sink.append(later.sink, lines_before)
    }
}

impl RowSink for ColumnSink {
    const WANTS_TIME: bool = true;

    #[inline(always)]
    fn accept(
        &mut self,
        line: u64,
        _axis: Axis,
        values: &[f64; 6],
        layout: &Layout,
    ) -> Result<(), IngestError> {
        let row = self.t_s.len();
        if row == self.max_rows {
            return Err(IngestError::TooManyRows {
                line,
                max: self.max_rows,
            });
        }
        if values[RATE] != 0.0 && self.moving.is_none() {
            self.moving = Some((row, values[RATE]));
        }
        if row == 0
            || self
                .jumps
                .last()
                .is_some_and(|&(r, l)| l + (row - r) as u64 != line)
        {
            self.jumps.push((row, line));
        }
        self.t_s.push(if layout.has_time {
            values[TIME]
        } else {
            f64::NAN
        });
        self.gyro[0].push(values[GX]);
        self.gyro[1].push(values[GY]);
        self.gyro[2].push(values[GZ]);
        Ok(())
    }

    fn rows_of(
        parser: &mut Parser<Self>,
        s: &[u8],
        p: usize,
        layout: &Layout,
    ) -> Result<(), IngestError> {
        ColumnSink::rows_in_parts(parser, s, p, layout, cores())
    }
}

/// Reads the columns of a static record, plain or compressed, streamed.
pub(crate) fn read_columns<R: Read>(
    reader: R,
    max_rows: usize,
) -> Result<Pass<ColumnSink>, IngestError> {
    pass_in_chunks(reader, ColumnSink::new(max_rows), CHUNK)
}

/// [`read_columns`] on a plain session in memory, read where it lies, in regions split over
/// the cores.
pub(crate) fn read_columns_in_memory(
    bytes: &[u8],
    max_rows: usize,
    consumed: &mut dyn FnMut(usize),
) -> Result<Pass<ColumnSink>, IngestError> {
    pass_in_memory(bytes, ColumnSink::new(max_rows), MEMORY_REGION, consumed)
}

/// What a pass over a CSV session found, besides what its sink collected.
pub(crate) struct Pass<S> {
    pub sink: S,
    pub rows: u64,
    pub has_time: bool,
    pub has_temperature: bool,
}

struct Parser<S> {
    layout: Option<Layout>,
    header_line: u64,
    /// The line being read, 1-based.
    line: u64,
    rows: u64,
    sink: S,
    /// The previous row's rate field and the `,` or `\n` that ended it, as up to 8
    /// little-endian bytes selected by `rate_mask`, the field's length and its value: the rows
    /// of a step repeat it, and comparing the text is much cheaper than converting it again.
    /// With no field cached, the mask is 0 and the text 1, which nothing matches.
    rate_text: u64,
    rate_mask: u64,
    rate_len: usize,
    rate_value: f64,
}

impl<S: RowSink> Parser<S> {
    fn new(sink: S) -> Self {
        Parser {
            layout: None,
            header_line: 0,
            line: 0,
            rows: 0,
            sink,
            rate_text: 1,
            rate_mask: 0,
            rate_len: 0,
            rate_value: 0.0,
        }
    }

    /// Consumes the whole lines of `region`, which ends with `\n`.
    fn feed(&mut self, region: &[u8]) -> Result<(), IngestError> {
        debug_assert_eq!(region.last(), Some(&b'\n'));
        let mut p = 0;
        let layout = match self.layout.take() {
            Some(layout) => layout,
            None => match self.header(region, &mut p)? {
                Some(layout) => layout,
                None => return Ok(()),
            },
        };
        let result = S::rows_of(self, region, p, &layout);
        self.layout = Some(layout);
        result
    }

    /// Skips comments and blank lines up to the header and reads it.
    fn header(&mut self, s: &[u8], p: &mut usize) -> Result<Option<Layout>, IngestError> {
        while *p < s.len() {
            let start = *p;
            *p = next_line(s, start);
            self.line += 1;
            let line = &s[start..*p - 1];
            let line = line.strip_suffix(b"\r").unwrap_or(line);
            if line.first() == Some(&b'#') || line.trim_ascii().is_empty() {
                continue;
            }
            self.header_line = self.line;
            return Layout::from_header(line, self.line).map(Some);
        }
        Ok(None)
    }

    /// Reads the rows of `s` from `p`: with the x86-64-v3 instructions (BMI1/BMI2/AVX2) when
    /// the CPU has them, else with the baseline ones. Both are the same code, so the same
    /// results bit for bit (Rust never fuses a multiply and an add on its own, so no rounding
    /// changes); `rows_scalar_and_v3_agree` checks it.
    fn rows(&mut self, s: &[u8], p: usize, layout: &Layout) -> Result<(), IngestError> {
        #[cfg(target_arch = "x86_64")]
        if v3_available() {
            // SAFETY: `rows_v3` only needs the CPU to have the features it is compiled for,
            // which `v3_available` has just checked at run time.
            return unsafe { self.rows_v3(s, p, layout) };
        }
        self.rows_scalar(s, p, layout)
    }

    /// The row loop compiled for the x86-64 baseline, which every x86-64 CPU runs.
    #[inline(never)]
    fn rows_scalar(&mut self, s: &[u8], p: usize, layout: &Layout) -> Result<(), IngestError> {
        self.rows_inline(s, p, layout)
    }

    /// The row loop compiled with BMI1/BMI2/AVX2 (x86-64-v3): the SWAR steps of
    /// `number::parse_common` and the field scans then take fewer instructions (`blsi`, `andn`,
    /// `shlx`/`shrx` instead of two or three each). The whole binary cannot be built for v3 (the
    /// CI machine may lack AVX2), so this copy is chosen at run time.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,bmi1,bmi2,lzcnt,popcnt")]
    fn rows_v3(&mut self, s: &[u8], p: usize, layout: &Layout) -> Result<(), IngestError> {
        self.rows_inline(s, p, layout)
    }

    #[inline(always)]
    fn rows_inline(&mut self, s: &[u8], mut p: usize, layout: &Layout) -> Result<(), IngestError> {
        while p < s.len() {
            self.line += 1;
            p = self.row(s, p, layout)?;
        }
        Ok(())
    }

    /// Reads the line starting at `start`; returns where the next line starts.
    #[inline(always)]
    fn row(&mut self, s: &[u8], start: usize, layout: &Layout) -> Result<usize, IngestError> {
        match s[start] {
            b'#' | b'\n' => return Ok(next_line(s, start)),
            b'\r' | b' ' | b'\t' => {
                let next = next_line(s, start);
                if s[start..next].trim_ascii().is_empty() {
                    return Ok(next);
                }
            }
            _ => {}
        }
        let mut values = [0.0f64; 6];
        let mut axis = Axis::X;
        let next = match layout.shape {
            Shape::Standard(tail) => {
                self.standard_fields(s, start, layout, tail, &mut values, &mut axis)?
            }
            Shape::Other => self.fields(s, start, layout, &mut values, &mut axis)?,
        };
        self.sink.accept(self.line, axis, &values, layout)?;
        self.rows += 1;
        Ok(next)
    }

    /// The fields of a row of [`Shape::Standard`] with the given tail.
    #[inline(always)]
    fn standard_fields(
        &mut self,
        s: &[u8],
        start: usize,
        layout: &Layout,
        tail: Tail,
        values: &mut [f64; 6],
        axis: &mut Axis,
    ) -> Result<usize, IngestError> {
        let (found, p) = self.axis_comma(s, start, 0, layout)?;
        *axis = found;
        let (rate, end) = self.rate(s, p, 1, layout)?;
        values[RATE] = rate;
        let p = self.comma(s, end, 1, layout)?;
        let (gx, p) = self.number_comma(s, p, 2, layout)?;
        values[GX] = gx;
        let (gy, p) = self.number_comma(s, p, 3, layout)?;
        values[GY] = gy;
        // Past gz: `t_s` is checked, and kept only for a sink that wants it, `temp_c` kept.
        let end = match tail {
            Tail::None => {
                let (gz, end) = self.number(s, p, 4, layout)?;
                values[GZ] = gz;
                end
            }
            Tail::Time => {
                let (gz, p) = self.number_comma(s, p, 4, layout)?;
                values[GZ] = gz;
                let (time, end) = self.number(s, p, 5, layout)?;
                if S::WANTS_TIME {
                    values[TIME] = time;
                }
                end
            }
            Tail::Temperature => {
                let (gz, p) = self.number_comma(s, p, 4, layout)?;
                values[GZ] = gz;
                let (temperature, end) = self.number(s, p, 5, layout)?;
                values[TEMPERATURE] = temperature;
                end
            }
            Tail::TimeTemperature => {
                let (gz, p) = self.number_comma(s, p, 4, layout)?;
                values[GZ] = gz;
                let (time, p) = self.number_comma(s, p, 5, layout)?;
                if S::WANTS_TIME {
                    values[TIME] = time;
                }
                let (temperature, end) = self.number(s, p, 6, layout)?;
                values[TEMPERATURE] = temperature;
                end
            }
            Tail::TemperatureTime => {
                let (gz, p) = self.number_comma(s, p, 4, layout)?;
                values[GZ] = gz;
                let (temperature, p) = self.number_comma(s, p, 5, layout)?;
                values[TEMPERATURE] = temperature;
                let (time, end) = self.number(s, p, 6, layout)?;
                if S::WANTS_TIME {
                    values[TIME] = time;
                }
                end
            }
        };
        Ok(after_last(s, end))
    }

    /// The fields of a row in any column order. Out of line, so that the straight-line code of
    /// the standard layouts stays compact.
    #[inline(never)]
    fn fields(
        &mut self,
        s: &[u8],
        mut p: usize,
        layout: &Layout,
        values: &mut [f64; 6],
        axis: &mut Axis,
    ) -> Result<usize, IngestError> {
        let last = layout.roles.len() - 1;
        for (col, &role) in layout.roles.iter().enumerate() {
            if col < last {
                p = match role {
                    Role::Value(RATE) => {
                        let (value, end) = self.rate(s, p, col, layout)?;
                        values[RATE] = value;
                        self.comma(s, end, col, layout)?
                    }
                    Role::Value(slot) => {
                        let (value, next) = self.number_comma(s, p, col, layout)?;
                        values[slot] = value;
                        next
                    }
                    Role::Axis => {
                        let (found, next) = self.axis_comma(s, p, col, layout)?;
                        *axis = found;
                        next
                    }
                    Role::Ignore => self.comma(s, field_end(s, p), col, layout)?,
                };
                continue;
            }
            let end = match role {
                Role::Value(RATE) => {
                    let (value, end) = self.rate(s, p, col, layout)?;
                    values[RATE] = value;
                    end
                }
                Role::Value(slot) => {
                    let (value, end) = self.number(s, p, col, layout)?;
                    values[slot] = value;
                    end
                }
                Role::Axis => {
                    let (found, end) = self.axis(s, p, col, layout)?;
                    *axis = found;
                    end
                }
                // Not reached: layouts are cut after the last column read.
                Role::Ignore => field_end(s, p),
            };
            p = after_last(s, end);
        }
        Ok(p)
    }

    /// Past a field that is not the last one read.
    #[inline(always)]
    fn comma(
        &self,
        s: &[u8],
        end: usize,
        col: usize,
        layout: &Layout,
    ) -> Result<usize, IngestError> {
        if s[end] == b',' {
            Ok(end + 1)
        } else {
            Err(self.too_few_fields(col, layout))
        }
    }

    #[cold]
    fn too_few_fields(&self, col: usize, layout: &Layout) -> IngestError {
        IngestError::TooFewFields {
            line: self.line,
            found: col as u64 + 1,
            column: col as u64 + 2,
            name: layout.names[col + 1].clone(),
        }
    }

    /// The rate field: within a step it repeats the previous row's text.
    #[inline(always)]
    fn rate(
        &mut self,
        s: &[u8],
        p: usize,
        col: usize,
        layout: &Layout,
    ) -> Result<(f64, usize), IngestError> {
        let Some(chunk) = s[p..].first_chunk::<8>() else {
            return self.number(s, p, col, layout);
        };
        let word = u64::from_le_bytes(*chunk);
        // The same bytes, terminator included: the same field, ended the same way.
        if word & self.rate_mask == self.rate_text {
            return Ok((self.rate_value, p + self.rate_len));
        }
        let (value, end) = self.number(s, p, col, layout)?;
        let covered = end - p + 1;
        // A `\r` is not cached: whether a `\n` follows it is not in the cached bytes.
        if covered <= 8 && s[end] != b'\r' {
            self.rate_mask = u64::MAX >> (64 - 8 * covered);
            self.rate_text = word & self.rate_mask;
            self.rate_len = end - p;
            self.rate_value = value;
        } else {
            (self.rate_mask, self.rate_text) = (0, 1);
        }
        Ok((value, end))
    }

    /// A number field: the value and where the field ends (at a terminator).
    #[inline(always)]
    fn number(
        &self,
        s: &[u8],
        p: usize,
        col: usize,
        layout: &Layout,
    ) -> Result<(f64, usize), IngestError> {
        if let Some((value, len)) = number::parse_common(&s[p..])
            && is_terminator(s, p + len)
        {
            return Ok((value, p + len));
        }
        self.number_slow(s, p, col, layout)
    }

    /// A number field that another field must follow: the value and where the next field
    /// starts. Checking for the comma alone is cheaper than for any terminator.
    #[inline(always)]
    fn number_comma(
        &self,
        s: &[u8],
        p: usize,
        col: usize,
        layout: &Layout,
    ) -> Result<(f64, usize), IngestError> {
        if let Some((value, len)) = number::parse_common(&s[p..])
            && s[p + len] == b','
        {
            return Ok((value, p + len + 1));
        }
        let (value, end) = self.number_slow(s, p, col, layout)?;
        Ok((value, self.comma(s, end, col, layout)?))
    }

    #[cold]
    #[inline(never)]
    fn number_slow(
        &self,
        s: &[u8],
        p: usize,
        col: usize,
        layout: &Layout,
    ) -> Result<(f64, usize), IngestError> {
        let end = field_end(s, p);
        let field = &s[p..end];
        match number::parse_field(field) {
            Ok(value) => Ok((value, end)),
            Err(kind) => {
                let (line, column, name, text) = self.place(col, layout, field);
                Err(match kind {
                    NumberError::NotANumber => IngestError::NotANumber {
                        line,
                        column,
                        name,
                        text,
                    },
                    NumberError::NotFinite => IngestError::NotFinite {
                        line,
                        column,
                        name,
                        text,
                    },
                    NumberError::InvalidUtf8 => IngestError::InvalidUtf8 {
                        line,
                        column,
                        name,
                        text,
                    },
                })
            }
        }
    }

    #[inline(always)]
    fn axis(
        &self,
        s: &[u8],
        p: usize,
        col: usize,
        layout: &Layout,
    ) -> Result<(Axis, usize), IngestError> {
        let axis = match s[p] {
            b'x' | b'X' => Axis::X,
            b'y' | b'Y' => Axis::Y,
            b'z' | b'Z' => Axis::Z,
            _ => return self.axis_slow(s, p, col, layout),
        };
        // `s[p]` is a letter, not the final newline, so `p + 1` is in the region.
        if is_terminator(s, p + 1) {
            Ok((axis, p + 1))
        } else {
            self.axis_slow(s, p, col, layout)
        }
    }

    /// The axis field when another field must follow: the axis and where the next field
    /// starts.
    #[inline(always)]
    fn axis_comma(
        &self,
        s: &[u8],
        p: usize,
        col: usize,
        layout: &Layout,
    ) -> Result<(Axis, usize), IngestError> {
        let axis = match s[p] {
            b'x' | b'X' => Some(Axis::X),
            b'y' | b'Y' => Some(Axis::Y),
            b'z' | b'Z' => Some(Axis::Z),
            _ => None,
        };
        // `s[p]` is then a letter, not the final newline, so `p + 1` is in the region.
        if let Some(axis) = axis
            && s[p + 1] == b','
        {
            return Ok((axis, p + 2));
        }
        let (axis, end) = self.axis_slow(s, p, col, layout)?;
        Ok((axis, self.comma(s, end, col, layout)?))
    }

    #[cold]
    #[inline(never)]
    fn axis_slow(
        &self,
        s: &[u8],
        p: usize,
        col: usize,
        layout: &Layout,
    ) -> Result<(Axis, usize), IngestError> {
        let end = field_end(s, p);
        let field = &s[p..end];
        let (line, column, name, text) = self.place(col, layout, field);
        let Ok(trimmed) = std::str::from_utf8(field.trim_ascii()) else {
            return Err(IngestError::InvalidUtf8 {
                line,
                column,
                name,
                text,
            });
        };
        Axis::from_name(trimmed)
            .map(|axis| (axis, end))
            .ok_or(IngestError::UnknownAxis {
                line,
                column,
                name,
                text,
            })
    }

    fn place(&self, col: usize, layout: &Layout, field: &[u8]) -> (u64, u64, String, String) {
        (
            self.line,
            col as u64 + 1,
            layout.names[col].clone(),
            excerpt(field),
        )
    }

    fn finish(self) -> Result<Pass<S>, IngestError> {
        let Some(layout) = self.layout else {
            return Err(IngestError::Empty);
        };
        if self.rows == 0 {
            return Err(IngestError::HeaderOnly {
                line: self.header_line,
            });
        }
        Ok(Pass {
            sink: self.sink,
            rows: self.rows,
            has_time: layout.has_time,
            has_temperature: layout.has_temperature,
        })
    }
}

/// Reads a CSV session, plain or gzip-compressed, into step accumulators.
pub(crate) fn read<R: Read>(reader: R) -> Result<Collected, IngestError> {
    read_in_chunks(reader, CHUNK)
}

/// Hands every sample of a CSV session, plain or gzip-compressed, to `consume`, in file order.
pub(crate) fn for_each_sample<R: Read, F: FnMut(Sample) -> std::io::Result<()>>(
    reader: R,
    consume: F,
) -> Result<Pass<SampleSink<F>>, IngestError> {
    pass_in_chunks(reader, SampleSink(consume), CHUNK)
}

/// [`read`], with the chunk size a parameter so tests can put chunk boundaries everywhere.
fn read_in_chunks<R: Read>(reader: R, chunk: usize) -> Result<Collected, IngestError> {
    let pass = pass_in_chunks(reader, StepSink::default(), chunk)?;
    Ok(Collected {
        table: pass.sink.table,
        rows: pass.rows,
        has_time: pass.has_time,
        has_temperature: pass.has_temperature,
    })
}

fn pass_in_chunks<R: Read, S: RowSink>(
    reader: R,
    sink: S,
    chunk: usize,
) -> Result<Pass<S>, IngestError> {
    let mut source = Source::sniff(reader)?;
    let mut parser = Parser::new(sink);
    // Room for the whole BOM in the first fill.
    let mut buf = vec![0u8; chunk.max(BOM.len())];
    let mut filled = source.fill(&mut buf)?;
    let mut eof = filled < buf.len();
    if buf[..filled].starts_with(BOM) {
        buf.copy_within(BOM.len()..filled, 0);
        filled -= BOM.len();
    }
    loop {
        if eof {
            if filled > 0 && buf[filled - 1] != b'\n' {
                // The sentinel the hot loop relies on; the file's last line may lack it.
                if filled == buf.len() {
                    buf.push(b'\n');
                } else {
                    buf[filled] = b'\n';
                }
                filled += 1;
            }
            if filled > 0 {
                parser.feed(&buf[..filled])?;
            }
            return parser.finish();
        }
        match memrchr(b'\n', &buf[..filled]) {
            Some(last) => {
                let end = last + 1;
                parser.feed(&buf[..end])?;
                buf.copy_within(end..filled, 0);
                filled -= end;
            }
            None => {
                if buf.len() >= MAX_LINE {
                    return Err(IngestError::LineTooLong {
                        line: parser.line + 1,
                        limit: MAX_LINE,
                    });
                }
                buf.resize(buf.len() * 2, 0);
            }
        }
        let wanted = buf.len() - filled;
        let got = source.fill(&mut buf[filled..])?;
        eof = got < wanted;
        filled += got;
    }
}

/// Bytes of a session in memory are read as regions of about this size (whole lines), each split
/// over the cores: one thread started per region instead of one per 512 KiB [`CHUNK`] (7 for the
/// standard session instead of 1, 64 for the million rows instead of 4), and, for a mapped
/// file, the pages of each region read can be given back before the next (peak memory stays
/// bounded for any file size).
const MEMORY_REGION: usize = 8 << 20;

/// Reads a plain (uncompressed) CSV session that is in memory in full, such as a mapped file,
/// with the results and errors of [`read`] on the same bytes: nothing is copied (only a last
/// line without its newline, at most [`MAX_LINE`] bytes), and no read waits for the disk
/// between regions. `consumed(n)` is told that `bytes[..n]` will not be looked at again.
pub(crate) fn read_in_memory(
    bytes: &[u8],
    consumed: &mut dyn FnMut(usize),
) -> Result<Collected, IngestError> {
    let pass = pass_in_memory(bytes, StepSink::default(), MEMORY_REGION, consumed)?;
    Ok(Collected {
        table: pass.sink.table,
        rows: pass.rows,
        has_time: pass.has_time,
        has_temperature: pass.has_temperature,
    })
}

/// The start of the first line of `region` (whole lines, ending with `\n`) that is at least
/// [`MAX_LINE`] bytes long without its newline, if there is one. Such a line covers a whole
/// aligned block of `MAX_LINE / 2` bytes, which then has no newline: one short search per block
/// finds the candidates, and only those are measured.
fn too_long_line(region: &[u8]) -> Option<usize> {
    const BLOCK: usize = MAX_LINE / 2;
    let mut at = 0;
    while at + BLOCK <= region.len() {
        if memchr(b'\n', &region[at..at + BLOCK]).is_none() {
            let start = memrchr(b'\n', &region[..at]).map_or(0, |i| i + 1);
            let end = at + BLOCK + memchr(b'\n', &region[at + BLOCK..]).expect("ends with \\n");
            if end - start >= MAX_LINE {
                return Some(start);
            }
        }
        at += BLOCK;
    }
    None
}

/// [`for_each_sample`] on a plain (uncompressed) CSV session that is in memory in full, read as
/// [`read_in_memory`] reads it: the same samples in the same order, and the same errors.
pub(crate) fn for_each_sample_in_memory<F: FnMut(Sample) -> std::io::Result<()>>(
    bytes: &[u8],
    consume: F,
    consumed: &mut dyn FnMut(usize),
) -> Result<Pass<SampleSink<F>>, IngestError> {
    pass_in_memory(bytes, SampleSink(consume), MEMORY_REGION, consumed)
}

fn pass_in_memory<S: RowSink>(
    bytes: &[u8],
    sink: S,
    region: usize,
    consumed: &mut dyn FnMut(usize),
) -> Result<Pass<S>, IngestError> {
    let mut parser = Parser::new(sink);
    let mut start = if bytes.starts_with(BOM) { BOM.len() } else { 0 };
    while start < bytes.len() {
        let rest = &bytes[start..];
        let take = rest.len().min(region);
        let end = match memrchr(b'\n', &rest[..take]) {
            Some(last) => last + 1,
            None => {
                // One line longer than a region, or the last line without its newline.
                let len = memchr(b'\n', rest).unwrap_or(rest.len());
                if len >= MAX_LINE {
                    return Err(IngestError::LineTooLong {
                        line: parser.line + 1,
                        limit: MAX_LINE,
                    });
                }
                if len == rest.len() {
                    let mut last = Vec::with_capacity(len + 1);
                    last.extend_from_slice(rest);
                    last.push(b'\n');
                    parser.feed(&last)?;
                    break;
                }
                len + 1
            }
        };
        if let Some(long) = too_long_line(&rest[..end]) {
            if long > 0 {
                parser.feed(&rest[..long])?;
            }
            return Err(IngestError::LineTooLong {
                line: parser.line + 1,
                limit: MAX_LINE,
            });
        }
        parser.feed(&rest[..end])?;
        start += end;
        consumed(start);
    }
    parser.finish()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::calib::steps::StepAccumulator;

    fn collect(text: &str) -> Result<Collected, IngestError> {
        read(text.as_bytes())
    }

    fn err(text: &str) -> IngestError {
        match collect(text) {
            Ok(_) => panic!("accepted: {text:?}"),
            Err(e) => e,
        }
    }

    #[test]
    fn reads_rows_in_any_column_order_and_ignores_other_columns() {
        let text =
            "# made by hand\n\n GZ ,\"Rate_DPS\",note,gy,AXIS,gx\n1,10,a,2,x,3\n4,10,b,5,X,6\n";
        let collected = collect(text).unwrap();
        assert_eq!(collected.rows, 2);
        assert!(!collected.has_time && !collected.has_temperature);
        let entries = collected.table.into_entries();
        assert_eq!(entries.len(), 1);
        let mut expected = StepAccumulator::new();
        expected.push([3.0, 2.0, 1.0]);
        expected.push([6.0, 5.0, 4.0]);
        assert_eq!(entries[0].accumulator, expected);
        assert_eq!((entries[0].axis, entries[0].rate_dps), (Axis::X, 10.0));
        assert_eq!(entries[0].first_line, 4);
    }

    #[test]
    fn crlf_bom_missing_final_newline_and_trailing_columns() {
        let text = "\u{feff}axis,rate_dps,gx,gy,gz,t_s,temp_c,extra\r\ny,-5,1,2,3,0.1,25,zz\r\ny,-5,1,2,3,0.2,26,\r\n# done\r\ny,-5,1,2,3,0.3,27";
        let collected = collect(text).unwrap();
        assert_eq!(collected.rows, 3);
        assert!(collected.has_time && collected.has_temperature);
        let step = collected.table.into_entries()[0]
            .accumulator
            .finish(Axis::Y, -5.0);
        assert_eq!(step.temperature_c, Some(26.0));
    }

    /// Every layout, straight-line or dispatched, reads the same rows to the same steps.
    #[test]
    fn all_layouts_read_the_same_values() {
        let rows = [
            [
                "x",
                "-120",
                "-121.47683",
                "0.0217",
                "-0.33490",
                "0.01",
                "24.5",
            ],
            [
                "x",
                "-120",
                "-121.47702",
                "0.02133",
                "-0.33361",
                "0.02",
                "24.75",
            ],
            ["y", "0", "1e-3", "+0.5", "-0", "0.03", "25"],
        ];
        let names = ["axis", "rate_dps", "gx", "gy", "gz", "t_s", "temp_c"];
        let layouts: [&[usize]; 7] = [
            &[0, 1, 2, 3, 4, 5, 6],
            &[0, 1, 2, 3, 4, 6, 5],
            &[0, 1, 2, 3, 4, 6],
            &[0, 1, 2, 3, 4, 9, 6],
            &[6, 4, 3, 2, 1, 0],
            &[9, 0, 1, 2, 3, 4, 6, 9],
            &[1, 0, 2, 3, 4, 6],
        ];
        let mut results = Vec::new();
        for layout in layouts {
            let header: Vec<&str> = layout
                .iter()
                .map(|&i| if i == 9 { "note" } else { names[i] })
                .collect();
            let mut text = header.join(",") + "\n";
            for row in &rows {
                let fields: Vec<&str> = layout
                    .iter()
                    .map(|&i| if i == 9 { "n" } else { row[i] })
                    .collect();
                text += &(fields.join(",") + "\n");
            }
            let collected = collect(&text).unwrap();
            assert!(collected.has_temperature);
            let steps: Vec<_> = collected
                .table
                .into_entries()
                .into_iter()
                .map(|e| e.accumulator.finish(e.axis, e.rate_dps))
                .collect();
            results.push(steps);
        }
        assert_eq!(results[0][0].count, 2);
        assert_eq!(results[0][1].mean, [1e-3, 0.5, -0.0]);
        for other in &results[1..] {
            assert_eq!(other, &results[0]);
        }
    }

    #[test]
    fn short_rows_in_the_straight_line_layouts() {
        let head = "axis,rate_dps,gx,gy,gz,t_s,temp_c\n";
        let e = err(&format!("{head}x,1,2,3,4,5\n"));
        assert_eq!(
            e.to_string(),
            "line 2: only 6 field(s), column 7 (temp_c) is missing"
        );
        let e = err(&format!("{head}x,1,2,3,4\r\n"));
        assert_eq!(
            e.to_string(),
            "line 2: only 5 field(s), column 6 (t_s) is missing"
        );
        let e = err("axis,rate_dps,gx,gy,gz\nx,1,2,3\n");
        assert_eq!(
            e.to_string(),
            "line 2: only 4 field(s), column 5 (gz) is missing"
        );
        let e = err("axis,rate_dps,gx,gy,gz\nx\n");
        assert_eq!(
            e.to_string(),
            "line 2: only 1 field(s), column 2 (rate_dps) is missing"
        );
    }

    #[test]
    fn spaces_around_values_are_allowed() {
        let collected = collect("axis,rate_dps,gx,gy,gz\n x , 10 ,1 , 2,3 \n").unwrap();
        assert_eq!(collected.rows, 1);
    }

    #[test]
    fn repeated_steps_are_pooled_and_keep_their_first_line() {
        let text = "axis,rate_dps,gx,gy,gz\nx,1,1,0,0\nx,2,2,0,0\nx,1,3,0,0\n";
        let entries = collect(text).unwrap().table.into_entries();
        assert_eq!(entries.len(), 2);
        assert_eq!(entries[0].accumulator.count(), 2);
        assert_eq!(entries[0].first_line, 2);
    }

    #[test]
    fn lines_split_across_chunks_are_reassembled() {
        let mut text = String::from("axis,rate_dps,gx,gy,gz\n");
        let mut expected = StepAccumulator::new();
        let mut i = 0u64;
        while text.len() < 3 * CHUNK + 17 {
            let g = [i as f64 * 0.001, -(i as f64) * 0.25, 1.5];
            text.push_str(&format!("z,-120,{},{},{}\n", g[0], g[1], g[2]));
            expected.push(g);
            i += 1;
        }
        let collected = collect(&text).unwrap();
        assert_eq!(collected.rows, i);
        assert_eq!(collected.table.into_entries()[0].accumulator, expected);
    }

    /// The entries of one sequential pass over `text`, which ends with a newline.
    fn one_pass(text: &str) -> (Vec<(Axis, u64, u64, StepAccumulator)>, u64) {
        let s = text.as_bytes();
        let mut parser = Parser::new(StepSink::default());
        let mut p = 0;
        let layout = parser.header(s, &mut p).unwrap().unwrap();
        parser.rows(s, p, &layout).unwrap();
        let rows = parser.rows;
        (entries_of(parser.sink.table), rows)
    }

    fn entries_of(table: StepTable) -> Vec<(Axis, u64, u64, StepAccumulator)> {
        table
            .into_entries()
            .into_iter()
            .map(|e| (e.axis, e.rate_dps.to_bits(), e.first_line, e.accumulator))
            .collect()
    }

    #[test]
    fn rows_read_in_two_halves_give_one_passs_accumulators_bit_for_bit() {
        // 60 steps of 300 rows (~560 KB, past PARALLEL_MIN), values with many digits so that a
        // different summation order would show in the last bits.
        let step_rows = |text: &mut String, axis: &str, rate: i32, rows: usize| {
            for i in 0..rows {
                let v = (rate as f64) * 1.000_37 + (i as f64 * 0.618_034).sin() * 0.123_456_789;
                text.push_str(&format!("{axis},{rate},{v},{},{}\n", v * 0.001, -v * 0.002));
            }
        };
        let header = "axis,rate_dps,gx,gy,gz\n";
        let plain = |extra: &dyn Fn(&mut String, usize)| {
            let mut text = String::from(header);
            for (k, rate) in (-30..30).enumerate() {
                step_rows(&mut text, ["x", "y", "z"][k % 3], rate * 10, 300);
                extra(&mut text, k);
            }
            text
        };
        let cases = [
            ("steps one after the other", plain(&|_, _| {})),
            // The first step comes back at the end: pooled with its first rows, in order.
            (
                "a step repeated in the later half",
                plain(&|t, k| {
                    if k == 59 {
                        step_rows(t, "x", -300, 7)
                    }
                }),
            ),
            // Comments inside every step's run, and in the one that straddles the middle.
            (
                "comments between rows",
                plain(&|t, k| {
                    if k % 2 == 0 {
                        t.push_str("# note\n\n")
                    }
                }),
            ),
            // Each step's rate written two ways: the text changes inside every step, so a
            // split where it changes falls inside a step, which is then read on by the earlier
            // parser.
            ("a rate written two ways", {
                let mut text = String::from(header);
                for (k, rate) in (-30..30).enumerate() {
                    let axis = ["x", "y", "z"][k % 3];
                    step_rows(&mut text, axis, rate * 10, 150);
                    let mut more = String::new();
                    step_rows(&mut more, axis, rate * 10, 150);
                    let plain_rate = format!("{axis},{},", rate * 10);
                    let decimal_rate = format!("{axis},{}.0,", rate * 10);
                    text.push_str(&more.replace(&plain_rate, &decimal_rate));
                }
                text
            }),
            // Steps that come back in turn: every later step was seen before.
            ("steps interleaved", {
                let mut text = String::from(header);
                for round in 0..20 {
                    for rate in [-10, 0, 10] {
                        step_rows(&mut text, "y", rate + round % 2, 150);
                    }
                }
                text
            }),
        ];
        for (name, text) in cases {
            assert!(text.len() > 2 * PARALLEL_MIN, "{name}: {}", text.len());
            let (want, want_rows) = one_pass(&text);
            let collected = collect(&text).unwrap();
            assert_eq!(collected.rows, want_rows, "{name}");
            assert_eq!(entries_of(collected.table), want, "{name}");
            // Split over as many parts as a larger machine would, the whole text one region.
            for parts in 2..=5 {
                let (got, got_rows) = in_parts(&text, parts);
                assert_eq!(got_rows, want_rows, "{name}, {parts} parts");
                assert_eq!(got, want, "{name}, {parts} parts");
            }
        }
    }

    /// A bad value in either piece of a parallel read is the error one pass reports, naming
    /// its line, and the first of two is the one reported.
    #[test]
    fn an_error_in_any_part_is_the_error_of_one_pass() {
        let mut text = String::from("axis,rate_dps,gx,gy,gz\n");
        for k in 0..30_000 {
            text.push_str(&format!("x,{},{}.25,0.5,-0.5\n", k / 200, k % 97));
        }
        let lines: Vec<&str> = text.lines().collect();
        for bad in [2, 7_001, 15_000, 29_999, 30_001] {
            for second in [None, Some(bad + 2_500)] {
                let mut broken: Vec<String> = lines.iter().map(|l| l.to_string()).collect();
                broken[bad - 1] = format!("x,{},1.2.3,0.5,-0.5", (bad - 2) / 200);
                if let Some(second) = second.filter(|&l| l <= broken.len()) {
                    broken[second - 1] = "x,1,oops,0,0".to_string();
                }
                let broken = broken.join("\n") + "\n";
                assert!(broken.len() > 2 * PARALLEL_MIN);
                let want = err(&broken).to_string();
                assert!(want.starts_with(&format!("line {bad},")), "{want}");
                for parts in 2..=4 {
                    let got = in_parts_result(&broken, parts).unwrap_err().to_string();
                    assert_eq!(got, want, "line {bad}, {parts} parts");
                }
            }
        }
    }

    fn in_parts_result(text: &str, parts: usize) -> Result<(), IngestError> {
        let s = text.as_bytes();
        let mut parser = Parser::new(StepSink::default());
        let mut p = 0;
        let layout = parser.header(s, &mut p)?.expect("a header");
        StepSink::rows_in_parts(&mut parser, s, p, &layout, parts)
    }

    /// The entries of `text`, which ends with a newline, read as one region in `parts` parts.
    fn in_parts(text: &str, parts: usize) -> (Vec<(Axis, u64, u64, StepAccumulator)>, u64) {
        let s = text.as_bytes();
        let mut parser = Parser::new(StepSink::default());
        let mut p = 0;
        let layout = parser.header(s, &mut p).unwrap().unwrap();
        StepSink::rows_in_parts(&mut parser, s, p, &layout, parts).unwrap();
        assert_eq!(parser.line, text.lines().count() as u64);
        let rows = parser.rows;
        (entries_of(parser.sink.table), rows)
    }

    #[test]
    fn the_split_looks_for_the_nearest_step_start() {
        let s = b"x,1,5\nx,1,6\nx,1.0,7\ny,1,8\ny,1,9\ny,1,9\n# c\n";
        // From inside the first step: back to its start is no split, so on to the next.
        assert_eq!(step_start_near(s, 0, 6), 12);
        assert_eq!(step_start_near(s, 0, 12), 12);
        // The nearer of the two ends of the step `y,1`.
        assert_eq!(step_start_near(s, 0, 26), 20);
        assert_eq!(step_start_near(s, 0, 32), 38);
        // Not searched before `lo`.
        assert_eq!(step_start_near(s, 26, 32), 38);
        // A line without two fields is not searched from.
        assert_eq!(step_start_near(s, 0, 38), 38);
    }

    #[test]
    fn a_long_line_grows_the_buffer_up_to_the_limit() {
        let wide = format!(
            "axis,rate_dps,gx,gy,gz,{}\nx,1,1,2,3,\n",
            // Longer than a chunk, shorter than the limit.
            "c,".repeat(CHUNK / 2 + 16)
        );
        assert_eq!(collect(&wide).unwrap().rows, 1);
        let huge = format!("axis,rate_dps,gx,gy,gz\n{}", "x".repeat(MAX_LINE + 10));
        let e = err(&huge);
        assert!(matches!(e, IngestError::LineTooLong { line: 2, .. }), "{e}");
    }

    #[test]
    fn header_errors_name_the_header_line() {
        let e = err("# c\naxis,rate_dps,gx,gz\n");
        assert_eq!(e.line(), Some(2));
        assert_eq!(
            e.to_string(),
            r#"line 2: missing required column `gy` (header found: "axis", "rate_dps", "gx", "gz")"#
        );
        let e = err("axis,rate_dps,gx,gy,gz,GX\n");
        assert_eq!(
            e.to_string(),
            "line 1, column 6: duplicate column `GX` (also column 3)"
        );
    }

    #[test]
    fn empty_and_header_only() {
        assert!(matches!(err(""), IngestError::Empty));
        assert!(matches!(err("# only\n\n\r\n"), IngestError::Empty));
        let e = err("\n# c\naxis,rate_dps,gx,gy,gz\n\n");
        assert_eq!(
            e.to_string(),
            "line 3: header only, the session has no data rows"
        );
    }

    #[test]
    fn value_errors_name_line_column_and_header() {
        let head = "axis,rate_dps,gx,gy,gz\nx,1,1,2,3\n";
        let cases = [
            (
                "x,1,12.3.4,2,3",
                r#"line 3, column 3 (gx): "12.3.4" is not a number"#,
            ),
            ("x,1,1,2,", r#"line 3, column 5 (gz): "" is not a number"#),
            (
                "x,1,1,nan,3",
                r#"line 3, column 4 (gy): "nan" is not a finite number"#,
            ),
            (
                "x,1e999,1,2,3",
                r#"line 3, column 2 (rate_dps): "1e999" is not a finite number"#,
            ),
            (
                "w,1,1,2,3",
                r#"line 3, column 1 (axis): unknown axis "w", expected x, y or z"#,
            ),
            (
                "xy,1,1,2,3",
                r#"line 3, column 1 (axis): unknown axis "xy", expected x, y or z"#,
            ),
            ("x,1,1", "line 3: only 3 field(s), column 4 (gy) is missing"),
            (
                "x,1,1\u{e9},2,3",
                "line 3, column 3 (gx): \"1\u{e9}\" is not a number",
            ),
        ];
        for (row, message) in cases {
            let e = err(&format!("{head}{row}\n"));
            assert_eq!(e.to_string(), message);
            assert_eq!(e.line(), Some(3));
        }
    }

    #[test]
    fn invalid_utf8_in_a_field_that_matters() {
        let mut data = b"axis,rate_dps,gx,gy,gz\n\xff,1,1,2,3\n".to_vec();
        let e = read(&data[..]).err().unwrap();
        assert!(
            matches!(
                e,
                IngestError::InvalidUtf8 {
                    line: 2,
                    column: 1,
                    ..
                }
            ),
            "{e}"
        );
        data = b"axis,rate_dps,gx,gy,gz\nx,1,1,2\xff,3\n".to_vec();
        let e = read(&data[..]).err().unwrap();
        assert!(
            matches!(
                e,
                IngestError::InvalidUtf8 {
                    line: 2,
                    column: 4,
                    ..
                }
            ),
            "{e}"
        );
        // Bytes in a column that is ignored do not matter.
        data = b"axis,rate_dps,gx,gy,gz,note\nx,1,1,2,3,\xff\xfe\n".to_vec();
        assert_eq!(read(&data[..]).unwrap().rows, 1);
    }

    #[test]
    fn long_offending_text_is_cut() {
        let e = err(&format!(
            "axis,rate_dps,gx,gy,gz\nx,1,{},2,3\n",
            "7a".repeat(200)
        ));
        let message = e.to_string();
        assert!(message.len() < 120, "{message}");
        assert!(message.contains('…'));
    }

    /// The row loop's two builds, for the x86-64 baseline and for x86-64-v3, on the same text
    /// (which ends with a newline): rows, lines and entries bit for bit, or the same error.
    #[cfg(target_arch = "x86_64")]
    fn scalar_and_v3(text: &str) -> Option<(String, String)> {
        if !v3_available() {
            return None;
        }
        let run = |v3: bool| {
            let s = text.as_bytes();
            let mut parser = Parser::new(StepSink::default());
            let result = match header_and_rows(&mut parser, s, v3) {
                Err(header) => return header,
                Ok(result) => result,
            };
            let entries = entries_of(parser.sink.table);
            let steps = format!(
                "{:?} rows {} line {} {:?}",
                result.map_err(|e| e.to_string()),
                parser.rows,
                parser.line,
                entries
            );
            // And every sample, `t_s` included, as a sample consumer gets them.
            let mut samples = Vec::new();
            let mut parser = Parser::new(SampleSink(|sample| {
                samples.push(sample);
                Ok(())
            }));
            let result = header_and_rows(&mut parser, s, v3).expect("the header was read above");
            let (rows, line) = (parser.rows, parser.line);
            drop(parser);
            format!(
                "{steps}\nsamples {:?} rows {rows} line {line} {samples:?}",
                result.map_err(|e| e.to_string())
            )
        };
        Some((run(false), run(true)))
    }

    /// Reads the header of `s`, then its rows with the v3 or the baseline row loop; a header
    /// that is not read is the outer error, as text.
    #[cfg(target_arch = "x86_64")]
    fn header_and_rows<S: RowSink>(
        parser: &mut Parser<S>,
        s: &[u8],
        v3: bool,
    ) -> Result<Result<(), IngestError>, String> {
        let mut p = 0;
        let layout = match parser.header(s, &mut p) {
            Ok(Some(layout)) => layout,
            other => return Err(format!("header: {other:?}")),
        };
        Ok(if v3 {
            // SAFETY: the caller checked `v3_available`.
            unsafe { parser.rows_v3(s, p, &layout) }
        } else {
            parser.rows_scalar(s, p, &layout)
        })
    }

    /// Sessions in every straight-line layout with rows of every shape (comments, blank and CRLF
    /// lines, rows longer than 64 bytes, extra and missing fields, values that `parse_common`
    /// does not take, errors), from a fixed pseudo-random sequence.
    fn standard_layout_texts() -> Vec<String> {
        let mut state = 0x9e37_79b9_7f4a_7c15u64;
        let mut next = move |n: u64| {
            state = state
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407);
            (state >> 33) % n
        };
        let tails: [&[&str]; 5] = [
            &[],
            &["t_s"],
            &["temp_c"],
            &["t_s", "temp_c"],
            &["temp_c", "t_s"],
        ];
        let mut texts = Vec::new();
        for (t, tail) in tails.iter().enumerate() {
            for variant in 0..4 {
                let mut text = format!(
                    "axis,rate_dps,gx,gy,gz{}\n",
                    tail.iter().map(|c| format!(",{c}")).collect::<String>()
                );
                let mut rate = 0i64;
                for row in 0..300 {
                    if next(40) == 0 {
                        rate = next(700) as i64 - 350;
                    }
                    let value = |next: &mut dyn FnMut(u64) -> u64| -> String {
                        match next(12) {
                            0 => format!("{}", next(2000) as f64 - 1000.0),
                            1 => format!("-{}.{:07}", next(10_000_000), next(10_000_000)),
                            2 => format!("{}e-{}", next(1000), next(5)),
                            3 => format!("+{}.{}", next(100), next(100)),
                            4 if variant == 3 => {
                                ["nan", "1x", "", " 2", "1e999"][next(5) as usize].to_string()
                            }
                            5 => format!("{:.12}", next(1 << 40) as f64 / 7.0),
                            _ => format!("{:.5}", (next(2_000_000) as f64 - 1e6) / 1e3),
                        }
                    };
                    let mut fields = vec![
                        ["x", "y", "z", "X", "Y", "Z"][next(6) as usize].to_string(),
                        rate.to_string(),
                    ];
                    for _ in 0..3 + tail.len() {
                        fields.push(value(&mut next));
                    }
                    let mut line = fields.join(",");
                    match next(30) {
                        0 if variant >= 1 => line = "# a comment, with commas,,,".to_string(),
                        1 if variant >= 1 => line.clear(),
                        2 if variant >= 2 => line.push_str(",extra"),
                        3 if variant >= 2 => line.truncate(line.rfind(',').unwrap()),
                        4 if variant >= 2 => line.push_str(&",9".repeat(12)),
                        _ => {}
                    }
                    text.push_str(&line);
                    text.push_str(if variant >= 1 && (t + row) % 3 == 0 {
                        "\r\n"
                    } else {
                        "\n"
                    });
                }
                texts.push(text);
            }
        }
        texts
    }

    #[cfg(target_arch = "x86_64")]
    #[test]
    fn rows_scalar_and_v3_agree() {
        let mut cases = vec![
            "axis,rate_dps,gx,gy,gz\nx,1,-123.13281,0.0217,-0.3349\ny,2,1e-3,+0.5,-0\n"
                .to_string(),
            "axis,rate_dps,gx,gy,gz,t_s,temp_c\r\nz,-5,1,2,3,0.1,25\r\n# c\r\n\r\nz,-5,1,2,3,0.2,26\r\n"
                .to_string(),
            " GZ ,\"Rate_DPS\",note,gy,AXIS,gx\n1,10,a,2,x,3\n4,10,b,5,X,6\n".to_string(),
        ];
        // Every error the rows can have, and values of every length around the fast path's.
        for row in [
            "x,1,12.3.4,2,3",
            "x,1,1,2,",
            "x,1,1,nan,3",
            "x,1e999,1,2,3",
            "w,1,1,2,3",
            "x,1,1",
            "x,1,1\u{e9},2,3",
            "x,1,12345678.5,1234567.1234567,-0.12345678",
            "x,1, 2 ,3,4",
            "x,1,1,2,3,extra",
        ] {
            cases.push(format!("axis,rate_dps,gx,gy,gz\nx,1,1,2,3\n{row}\n"));
        }
        // The last row right at the end of the region, shorter than the fast path's 18 bytes.
        cases.push("axis,rate_dps,gx,gy,gz\nx,1,1,2,3\nx,1,1,2,-0.5\n".to_string());
        // Each case again between longer runs of rows.
        let rows = "x,10,-306.83882,-0.03237,0.22219\n".repeat(5);
        for case in cases.clone() {
            let (header, body) = case.split_at(case.find('\n').unwrap() + 1);
            let row = if header.starts_with("axis,rate_dps,gx,gy,gz,") {
                "x,10,-306.83882,-0.03237,0.22219,1.5,24.5\n".repeat(5)
            } else {
                rows.clone()
            };
            cases.push(format!("{header}{row}{body}{row}"));
        }
        cases.extend(standard_layout_texts());
        for text in cases {
            if let Some((scalar, v3)) = scalar_and_v3(&text) {
                assert_eq!(scalar, v3, "{text:?}");
            }
        }
    }

    /// What reading `bytes` gave: rows, flags and entries bit for bit, or the error's text.
    fn outcome(result: Result<Collected, IngestError>) -> String {
        match result {
            Ok(c) => format!(
                "rows {} time {} temperature {} {:?}",
                c.rows,
                c.has_time,
                c.has_temperature,
                entries_of(c.table)
            ),
            Err(e) => format!("error {e}"),
        }
    }

    /// Texts that put the in-memory reader's region ends and line-length checks to the test.
    fn in_memory_cases() -> Vec<Vec<u8>> {
        let mut steps = String::from("axis,rate_dps,gx,gy,gz\n");
        for k in 0..40 {
            for i in 0..25 {
                let v = f64::from(k * 10 - 200) + (f64::from(i) * 0.618).sin() * 0.123_456_7;
                steps.push_str(&format!(
                    "{},{},{v:.5},{:.5},1.5\n",
                    ["x", "y", "z"][k as usize % 3],
                    k * 10 - 200,
                    v * 0.01
                ));
            }
        }
        let long = "c,".repeat(MAX_LINE / 2);
        let mut cases: Vec<Vec<u8>> = vec![
            steps.clone().into_bytes(),
            // The last line without its newline; a BOM; CRLF; comments.
            format!("\u{feff}# c\r\n{}", steps.trim_end().replace('\n', "\r\n")).into_bytes(),
            steps.trim_end().to_string().into_bytes(),
            // An error in the middle names its line.
            format!("{steps}x,1,2,zz,4\n{steps}").into_bytes(),
            format!("axis,rate_dps,gx,gy,gz,{long}\nx,1,2,3,4\n").into_bytes(),
            format!(
                "axis,rate_dps,gx,gy,gz\n{}x,1,2,3,4\n",
                "a".repeat(3 * MAX_LINE)
            )
            .into_bytes(),
            b"\xef\xbb\xbf".to_vec(),
            b"# only\n".to_vec(),
            b"axis,rate_dps,gx,gy,gz\n".to_vec(),
        ];
        // A line of exactly MAX_LINE bytes is refused, one byte shorter is read (as an ignored
        // column), in the middle and as the unterminated last line.
        let head = "axis,rate_dps,gx,gy,gz,n\n";
        for filler in [MAX_LINE - 10, MAX_LINE - 11].map(|n| "a".repeat(n)) {
            cases.push(format!("{head}x,1,2,3,4,{filler}\nx,1,2,3,4,n\n").into_bytes());
            cases.push(format!("{head}x,1,2,3,4,n\nx,1,2,3,4,{filler}").into_bytes());
        }
        // Time and temperature columns, in gyrocal's order and in another.
        let timed = steps
            .replace("gz\n", "gz,t_s,temp_c\n")
            .replace(",1.5\n", ",1.5,0.125,24.5\n");
        cases.push(
            timed
                .replace("axis,rate_dps,", "rate_dps,axis,")
                .into_bytes(),
        );
        cases.push(timed.into_bytes());
        cases
    }

    /// Region sizes from one byte (every line its own region) to the real one.
    const REGIONS: [usize; 6] = [1, 7, 100, 4096, MAX_LINE + 3, MEMORY_REGION];

    /// Reading from memory, in regions of any size, gives what the streaming reader gives on
    /// the same bytes, errors (and their line numbers) included; `consumed` only moves forward,
    /// to whole lines.
    #[test]
    fn in_memory_regions_read_as_the_stream_does() {
        for bytes in &in_memory_cases() {
            let want = outcome(read(&bytes[..]));
            for region in REGIONS {
                let mut last = 0;
                let mut consumed = |n: usize| {
                    assert!(n > last && n <= bytes.len() && bytes[n - 1] == b'\n');
                    last = n;
                };
                let got =
                    pass_in_memory(bytes, StepSink::default(), region, &mut consumed).map(|pass| {
                        Collected {
                            table: pass.sink.table,
                            rows: pass.rows,
                            has_time: pass.has_time,
                            has_temperature: pass.has_temperature,
                        }
                    });
                let got = outcome(got);
                assert_eq!(
                    got,
                    want,
                    "region {region}: {}",
                    excerpt(&bytes[..bytes.len().min(60)])
                );
            }
        }
    }

    /// Samples read from memory are those of the streaming reader, bit for bit and in order, up
    /// to the same error, whatever the region size (`gyrocal apply` of a mapped file).
    #[test]
    fn in_memory_samples_are_the_streamed_ones() {
        fn samples(
            pass: impl FnOnce(&mut dyn FnMut(Sample) -> std::io::Result<()>) -> Result<u64, IngestError>,
        ) -> (Vec<Sample>, String) {
            let mut samples = Vec::new();
            let result = pass(&mut |sample| {
                samples.push(sample);
                Ok(())
            });
            let result = match result {
                Ok(rows) => format!("rows {rows}"),
                Err(e) => format!("error {e}"),
            };
            (samples, result)
        }
        for bytes in &in_memory_cases() {
            let want = samples(|consume| for_each_sample(&bytes[..], consume).map(|p| p.rows));
            for region in REGIONS {
                let got = samples(|consume| {
                    pass_in_memory(bytes, SampleSink(consume), region, &mut |_| {}).map(|p| p.rows)
                });
                // Debug prints every f64 in its shortest exact form: equal texts, equal bits.
                assert_eq!(
                    format!("{got:?}"),
                    format!("{want:?}"),
                    "region {region}: {}",
                    excerpt(&bytes[..bytes.len().min(60)])
                );
            }
        }
    }

    /// Every sample handed out has the values of its row, `t_s` included, in every layout
    /// with a time column (the straight-line ones once handed out 0 for `t_s`).
    #[test]
    fn samples_carry_their_time_and_temperature() {
        let names = ["axis", "rate_dps", "gx", "gy", "gz", "t_s", "temp_c"];
        let rows = [
            ["x", "-120", "1.5", "2.25", "-3", "0.001", "24.5"],
            ["y", "10", "4", "5", "6", "12.5", "25"],
        ];
        let layouts: [&[usize]; 4] = [
            &[0, 1, 2, 3, 4, 5],
            &[0, 1, 2, 3, 4, 5, 6],
            &[0, 1, 2, 3, 4, 6, 5],
            &[5, 0, 1, 2, 3, 4, 6],
        ];
        for layout in layouts {
            let line = |fields: &dyn Fn(usize) -> &'static str| {
                layout
                    .iter()
                    .map(|&i| fields(i))
                    .collect::<Vec<_>>()
                    .join(",")
                    + "\n"
            };
            let mut text = line(&|i| names[i]);
            for row in &rows {
                text += &line(&|i| row[i]);
            }
            let mut samples = Vec::new();
            for_each_sample(text.as_bytes(), |sample| {
                samples.push(sample);
                Ok(())
            })
            .unwrap();
            let has_temperature = layout.contains(&6);
            let want: Vec<Sample> = rows
                .iter()
                .map(|row| Sample {
                    axis: Axis::from_name(row[0]).unwrap(),
                    rate_dps: row[1].parse().unwrap(),
                    gyro: [2, 3, 4].map(|i| row[i].parse().unwrap()),
                    t_s: Some(row[5].parse().unwrap()),
                    temp_c: has_temperature.then(|| row[6].parse().unwrap()),
                })
                .collect();
            assert_eq!(samples, want, "{text:?}");
        }
    }

    mod chunking {
        use super::super::*;
        use proptest::prelude::*;

        /// Rows, and per step: axis, rate bits, first line, mean bits.
        type Summary = (u64, Vec<(Axis, u64, u64, [u64; 3])>);

        fn summary(collected: Collected) -> Summary {
            let rows = collected.rows;
            let steps = collected
                .table
                .into_entries()
                .into_iter()
                .map(|e| {
                    let step = e.accumulator.finish(e.axis, e.rate_dps);
                    (
                        e.axis,
                        e.rate_dps.to_bits(),
                        e.first_line,
                        step.mean.map(f64::to_bits),
                    )
                })
                .collect();
            (rows, steps)
        }

        proptest! {
            #![proptest_config(ProptestConfig::with_cases(300))]

            /// Wherever the chunk boundaries fall (inside a number, between `\r` and `\n`, in
            /// the BOM, in the header), the result is the same as reading in one piece.
            #[test]
            fn chunk_boundaries_do_not_matter(
                chunk in 1usize..80,
                rows in proptest::collection::vec(
                    ("[xyzXYZ]", -3i32..3, -1e4f64..1e4, -1.0f64..1.0, "(\\r)?"), 1..40),
                bom in any::<bool>(),
                comment in any::<bool>(),
            ) {
                let mut text = String::new();
                if bom {
                    text.push('\u{feff}');
                }
                if comment {
                    text.push_str("# exported by hand\n\n");
                }
                text.push_str("axis,rate_dps,gx,gy,gz,note\n");
                for (axis, rate, big, small, cr) in &rows {
                    text.push_str(&format!("{axis},{rate},{big},{small:.5},{},n{cr}\n", -small));
                }
                #[cfg(target_arch = "x86_64")]
                if let Some((scalar, v3)) = super::scalar_and_v3(&text) {
                    prop_assert_eq!(scalar, v3);
                }
                let whole = summary(read_in_chunks(text.as_bytes(), 1 << 20).unwrap());
                let pieces = summary(read_in_chunks(text.as_bytes(), chunk).unwrap());
                prop_assert_eq!(whole, pieces);
            }
        }
    }
}
