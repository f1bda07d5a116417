//! The JSON session reader.
//!
//! The document is never built in memory: serde seeds walk it and push each sample into the
//! accumulator of its step object as serde_json parses it, so memory does not grow with the
//! number of samples. A step object's `axis` and `rate_dps` may come after its `samples`, so a
//! step object fills an accumulator of its own, pooled into the session's step when the object
//! closes. serde_path_to_error records where in the document an error happened.

use super::Collected;
use super::decompress::Source;
use super::error::{IngestError, excerpt};
use super::table::{MAX_STEPS, StepTable};
use crate::calib::axis::Axis;
use crate::calib::steps::StepAccumulator;
use serde::de::{self, DeserializeSeed, Deserializer, IgnoredAny, MapAccess, SeqAccess, Visitor};
use std::cell::{Cell, RefCell};
use std::fmt;
use std::io::{self, Read};

/// The value of the optional `format` field of a JSON session.
pub const FORMAT: &str = "gyrocal-session/1";
const CHUNK: usize = 64 * 1024;
const TOP_FIELDS: &[&str] = &["format", "steps"];
const STEP_FIELDS: &[&str] = &["axis", "rate_dps", "samples", "temp_c", "t_s"];

/// What the reader feeding serde_json has seen, for the visitors and for error reports.
#[derive(Default)]
struct Progress {
    newlines: Cell<u64>,
    /// Whether anything but whitespace came, to tell an empty upload from a truncated one.
    nonblank: Cell<bool>,
    /// serde_json keeps only the kind of an I/O error; the error itself waits here.
    failure: RefCell<Option<IngestError>>,
}

/// Feeds serde_json from the (decompressed) source, counting the newlines it has consumed.
/// serde_json reads one byte at a time and holds at most one byte of look-ahead, so the count
/// is the line serde_json is on.
struct Counting<'p, R> {
    source: Source<R>,
    buf: Vec<u8>,
    pos: usize,
    len: usize,
    progress: &'p Progress,
}

impl<R: Read> Read for Counting<'_, R> {
    fn read(&mut self, out: &mut [u8]) -> io::Result<usize> {
        if self.pos == self.len {
            match self.source.read(&mut self.buf) {
                Ok(n) => {
                    self.pos = 0;
                    self.len = n;
                }
                Err(e) => {
                    let kind = match &e {
                        IngestError::Io(io) | IngestError::Gzip(io) => io.kind(),
                        _ => io::ErrorKind::Other,
                    };
                    self.progress.failure.replace(Some(e));
                    return Err(io::Error::new(kind, "session source failed"));
                }
            }
        }
        // serde_json asks for one byte at a time.
        if let ([slot], Some(&byte)) = (&mut *out, self.buf[..self.len].get(self.pos)) {
            *slot = byte;
            self.pos += 1;
            if byte == b'\n' {
                self.progress.newlines.set(self.progress.newlines.get() + 1);
            }
            if !self.progress.nonblank.get() && !byte.is_ascii_whitespace() {
                self.progress.nonblank.set(true);
            }
            return Ok(1);
        }
        let n = out.len().min(self.len - self.pos);
        let chunk = &self.buf[self.pos..self.pos + n];
        out[..n].copy_from_slice(chunk);
        self.pos += n;
        let newlines = chunk.iter().filter(|&&b| b == b'\n').count() as u64;
        self.progress
            .newlines
            .set(self.progress.newlines.get() + newlines);
        if !self.progress.nonblank.get() && chunk.iter().any(|b| !b.is_ascii_whitespace()) {
            self.progress.nonblank.set(true);
        }
        Ok(n)
    }
}

struct State<'p> {
    table: StepTable,
    rows: u64,
    /// Set by the first step: later steps must agree, as a CSV column is there for every row.
    has_time: Option<bool>,
    has_temperature: Option<bool>,
    progress: &'p Progress,
}

/// Reads a JSON session, plain or gzip-compressed, into step accumulators.
pub(crate) fn read<R: Read>(reader: R) -> Result<Collected, IngestError> {
    let progress = Progress::default();
    let mut input = Counting {
        source: Source::sniff(reader)?,
        buf: vec![0; CHUNK],
        pos: 0,
        len: 0,
        progress: &progress,
    };
    let mut de = serde_json::Deserializer::from_reader(&mut input);
    let mut state = State {
        table: StepTable::default(),
        rows: 0,
        has_time: None,
        has_temperature: None,
        progress: &progress,
    };
    let mut track = serde_path_to_error::Track::new();
    let result = SessionSeed { state: &mut state }
        .deserialize(serde_path_to_error::Deserializer::new(&mut de, &mut track))
        .and_then(|()| de.end());
    if let Err(e) = result {
        return Err(convert(e, track.path(), &progress));
    }
    Ok(Collected {
        table: state.table,
        rows: state.rows,
        has_time: state.has_time.unwrap_or(false),
        has_temperature: state.has_temperature.unwrap_or(false),
    })
}

fn convert(
    e: serde_json::Error,
    path: serde_path_to_error::Path,
    progress: &Progress,
) -> IngestError {
    if e.is_io() {
        return progress
            .failure
            .take()
            .unwrap_or_else(|| IngestError::Io(io::Error::other(e)));
    }
    if e.is_eof() && !progress.nonblank.get() {
        return IngestError::Empty;
    }
    let (line, column) = (e.line() as u64, e.column() as u64);
    let message = e.to_string();
    let suffix = format!(" at line {line} column {column}");
    let message = message.strip_suffix(&suffix).unwrap_or(&message).to_owned();
    let path = match path.iter().next() {
        None => "(root)".to_owned(),
        Some(_) => path.to_string(),
    };
    IngestError::Json {
        line,
        column,
        path,
        message,
    }
}

/// Deserializes a map key to its index in `names`; anything else is an unknown field.
struct FieldSeed(&'static [&'static str]);

impl<'de> DeserializeSeed<'de> for FieldSeed {
    type Value = usize;

    fn deserialize<D: Deserializer<'de>>(self, deserializer: D) -> Result<usize, D::Error> {
        deserializer.deserialize_identifier(self)
    }
}

impl Visitor<'_> for FieldSeed {
    type Value = usize;

    fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
        write!(f, "one of the fields {}", self.0.join(", "))
    }

    fn visit_str<E: de::Error>(self, v: &str) -> Result<usize, E> {
        self.0
            .iter()
            .position(|name| *name == v)
            .ok_or_else(|| E::unknown_field(&excerpt(v.as_bytes()), self.0))
    }
}

struct SessionSeed<'s, 'p> {
    state: &'s mut State<'p>,
}

impl<'de> DeserializeSeed<'de> for SessionSeed<'_, '_> {
    type Value = ();

    fn deserialize<D: Deserializer<'de>>(self, deserializer: D) -> Result<(), D::Error> {
        deserializer.deserialize_map(self)
    }
}

impl<'de> Visitor<'de> for SessionSeed<'_, '_> {
    type Value = ();

    fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
        f.write_str("a session object {\"steps\": [...]}")
    }

    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<(), A::Error> {
        let mut seen = [false; 2];
        while let Some(field) = map.next_key_seed(FieldSeed(TOP_FIELDS))? {
            if std::mem::replace(&mut seen[field], true) {
                return Err(de::Error::duplicate_field(TOP_FIELDS[field]));
            }
            match TOP_FIELDS[field] {
                "format" => map.next_value_seed(FormatSeed)?,
                _ => map.next_value_seed(StepsSeed {
                    state: &mut *self.state,
                })?,
            }
        }
        if !seen[1] {
            return Err(de::Error::missing_field("steps"));
        }
        Ok(())
    }
}

/// The `format` field; checked inside the value so that errors point at it.
struct FormatSeed;

impl<'de> DeserializeSeed<'de> for FormatSeed {
    type Value = ();

    fn deserialize<D: Deserializer<'de>>(self, deserializer: D) -> Result<(), D::Error> {
        deserializer.deserialize_str(self)
    }
}

impl Visitor<'_> for FormatSeed {
    type Value = ();

    fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
        write!(f, "the format name {FORMAT:?}")
    }

    fn visit_str<E: de::Error>(self, v: &str) -> Result<(), E> {
        if v == FORMAT {
            Ok(())
        } else {
            Err(E::custom(format!(
                "unsupported format {:?}, expected {FORMAT:?}",
                excerpt(v.as_bytes())
            )))
        }
    }
}

struct StepsSeed<'s, 'p> {
    state: &'s mut State<'p>,
}

impl<'de> DeserializeSeed<'de> for StepsSeed<'_, '_> {
    type Value = ();

    fn deserialize<D: Deserializer<'de>>(self, deserializer: D) -> Result<(), D::Error> {
        deserializer.deserialize_seq(self)
    }
}

impl<'de> Visitor<'de> for StepsSeed<'_, '_> {
    type Value = ();

    fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
        f.write_str("an array of step objects")
    }

    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<(), A::Error> {
        let mut steps = 0u64;
        while seq
            .next_element_seed(StepSeed {
                state: &mut *self.state,
            })?
            .is_some()
        {
            steps += 1;
        }
        if steps == 0 {
            return Err(de::Error::custom("the session has no steps"));
        }
        Ok(())
    }
}

struct StepSeed<'s, 'p> {
    state: &'s mut State<'p>,
}

impl<'de> DeserializeSeed<'de> for StepSeed<'_, '_> {
    type Value = ();

    fn deserialize<D: Deserializer<'de>>(self, deserializer: D) -> Result<(), D::Error> {
        deserializer.deserialize_map(self)
    }
}

/// Checks that an optional per-sample array is given for every step or for none.
fn consistent<E: de::Error>(seen: &mut Option<bool>, has: bool, field: &str) -> Result<(), E> {
    match *seen {
        None => {
            *seen = Some(has);
            Ok(())
        }
        Some(first) if first == has => Ok(()),
        Some(first) => Err(E::custom(format!(
            "`{field}` is {} here but {} in the first step; give it for every step or for none",
            if has { "given" } else { "missing" },
            if first { "given" } else { "missing" },
        ))),
    }
}

impl<'de> Visitor<'de> for StepSeed<'_, '_> {
    type Value = ();

    fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
        f.write_str("a step object {\"axis\", \"rate_dps\", \"samples\"}")
    }

    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<(), A::Error> {
        let first_line = self.state.progress.newlines.get() + 1;
        let mut accumulator = StepAccumulator::new();
        let mut axis = None;
        let mut rate_dps = None;
        let mut samples = None;
        let mut temperatures = None;
        let mut times = None;
        let mut seen = [false; 5];
        while let Some(field) = map.next_key_seed(FieldSeed(STEP_FIELDS))? {
            if std::mem::replace(&mut seen[field], true) {
                return Err(de::Error::duplicate_field(STEP_FIELDS[field]));
            }
            match STEP_FIELDS[field] {
                "axis" => axis = Some(map.next_value_seed(AxisSeed)?),
                "rate_dps" => rate_dps = Some(map.next_value::<f64>()?),
                "samples" => {
                    samples = Some(map.next_value_seed(SamplesSeed {
                        accumulator: &mut accumulator,
                    })?)
                }
                "temp_c" => {
                    temperatures = Some(map.next_value_seed(ValuesSeed {
                        accumulator: Some(&mut accumulator),
                    })?)
                }
                _ => times = Some(map.next_value_seed(ValuesSeed { accumulator: None })?),
            }
        }
        let axis = axis.ok_or_else(|| de::Error::missing_field("axis"))?;
        let rate_dps = rate_dps.ok_or_else(|| de::Error::missing_field("rate_dps"))?;
        let samples = samples.ok_or_else(|| de::Error::missing_field("samples"))?;
        if samples == 0 {
            return Err(de::Error::custom(
                "`samples` is empty; a step needs samples",
            ));
        }
        for (name, count) in [("temp_c", temperatures), ("t_s", times)] {
            if let Some(count) = count
                && count != samples
            {
                return Err(de::Error::custom(format!(
                    "`{name}` has {count} value(s) for {samples} sample(s)"
                )));
            }
        }
        let state = &mut *self.state;
        consistent(&mut state.has_temperature, temperatures.is_some(), "temp_c")?;
        consistent(&mut state.has_time, times.is_some(), "t_s")?;
        let slot = state.table.slot(axis, rate_dps, first_line).map_err(|_| {
            de::Error::custom(format!(
                "more than {MAX_STEPS} distinct steps (axis, rate) in one session"
            ))
        })?;
        state.table.accumulator(slot).merge(&accumulator);
        state.rows += samples;
        Ok(())
    }
}

struct AxisSeed;

impl<'de> DeserializeSeed<'de> for AxisSeed {
    type Value = Axis;

    fn deserialize<D: Deserializer<'de>>(self, deserializer: D) -> Result<Axis, D::Error> {
        deserializer.deserialize_str(self)
    }
}

impl Visitor<'_> for AxisSeed {
    type Value = Axis;

    fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
        f.write_str("an axis name \"x\", \"y\" or \"z\"")
    }

    fn visit_str<E: de::Error>(self, v: &str) -> Result<Axis, E> {
        Axis::from_name(v).ok_or_else(|| {
            E::custom(format!(
                "unknown axis {:?}, expected x, y or z",
                excerpt(v.as_bytes())
            ))
        })
    }
}

/// The `samples` array; pushes each `[gx, gy, gz]` and returns how many there were.
struct SamplesSeed<'a> {
    accumulator: &'a mut StepAccumulator,
}

impl<'de> DeserializeSeed<'de> for SamplesSeed<'_> {
    type Value = u64;

    fn deserialize<D: Deserializer<'de>>(self, deserializer: D) -> Result<u64, D::Error> {
        deserializer.deserialize_seq(self)
    }
}

impl<'de> Visitor<'de> for SamplesSeed<'_> {
    type Value = u64;

    fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
        f.write_str("an array of samples [gx, gy, gz]")
    }

    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<u64, A::Error> {
        let mut count = 0;
        while let Some(sample) = seq.next_element_seed(SampleSeed)? {
            self.accumulator.push(sample);
            count += 1;
        }
        Ok(count)
    }
}

struct SampleSeed;

impl<'de> DeserializeSeed<'de> for SampleSeed {
    type Value = [f64; 3];

    fn deserialize<D: Deserializer<'de>>(self, deserializer: D) -> Result<[f64; 3], D::Error> {
        deserializer.deserialize_seq(self)
    }
}

impl<'de> Visitor<'de> for SampleSeed {
    type Value = [f64; 3];

    fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
        f.write_str("a sample [gx, gy, gz] of three numbers")
    }

    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<[f64; 3], A::Error> {
        let mut sample = [0.0; 3];
        for (i, value) in sample.iter_mut().enumerate() {
            *value = seq
                .next_element()?
                .ok_or_else(|| de::Error::invalid_length(i, &self))?;
        }
        if seq.next_element::<IgnoredAny>()?.is_some() {
            return Err(de::Error::custom(
                "a sample has more than three values; expected [gx, gy, gz]",
            ));
        }
        Ok(sample)
    }
}

/// A `temp_c` or `t_s` array; temperatures go to the step's accumulator. Returns the count.
struct ValuesSeed<'a> {
    accumulator: Option<&'a mut StepAccumulator>,
}

impl<'de> DeserializeSeed<'de> for ValuesSeed<'_> {
    type Value = u64;

    fn deserialize<D: Deserializer<'de>>(self, deserializer: D) -> Result<u64, D::Error> {
        deserializer.deserialize_seq(self)
    }
}

impl<'de> Visitor<'de> for ValuesSeed<'_> {
    type Value = u64;

    fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
        f.write_str("an array of numbers, one per sample")
    }

    fn visit_seq<A: SeqAccess<'de>>(mut self, mut seq: A) -> Result<u64, A::Error> {
        let mut count = 0;
        while let Some(value) = seq.next_element::<f64>()? {
            if let Some(accumulator) = self.accumulator.as_deref_mut() {
                accumulator.push_temperature(value);
            }
            count += 1;
        }
        Ok(count)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn err(text: &str) -> IngestError {
        match read(text.as_bytes()) {
            Ok(_) => panic!("accepted: {text}"),
            Err(e) => e,
        }
    }

    #[test]
    fn reads_steps_in_any_field_order_and_pools_repeats() {
        let text = r#"{"steps": [
            {"samples": [[1, 2, 3], [4, 5, 6]], "rate_dps": 10, "axis": "X", "temp_c": [20, 22]},
            {"axis": "y", "rate_dps": -10.5, "samples": [[0.5, 0, 0]], "temp_c": [1]},
            {"axis": "x", "rate_dps": 10.0, "samples": [[7, 8, 9]], "temp_c": [24]}
        ], "format": "gyrocal-session/1"}"#;
        let collected = read(text.as_bytes()).unwrap();
        assert_eq!(collected.rows, 4);
        assert!(collected.has_temperature && !collected.has_time);
        let entries = collected.table.into_entries();
        assert_eq!(entries.len(), 2);
        assert_eq!(entries[0].first_line, 2);
        assert_eq!(entries[1].first_line, 3);
        let step = entries[0].accumulator.finish(Axis::X, 10.0);
        assert_eq!(step.count, 3);
        assert_eq!(step.mean, [4.0, 5.0, 6.0]);
        assert_eq!(step.temperature_c, Some(22.0));
    }

    #[test]
    fn errors_name_line_column_and_path() {
        let text = "{\"steps\": [\n{\"axis\": \"x\", \"rate_dps\": 1, \"samples\": [[1, 2, 3],\n [1, \"a\", 3]]}]}";
        let e = err(text);
        assert_eq!(e.json_path(), Some("steps[0].samples[1][1]"));
        assert_eq!(e.line(), Some(3));
        assert_eq!(
            e.to_string(),
            "line 3, column 8 at steps[0].samples[1][1]: invalid type: string \"a\", expected f64"
        );
    }

    #[test]
    fn semantic_errors_are_located() {
        let cases = [
            (
                r#"{"steps": [{"axis": "w", "rate_dps": 1, "samples": [[1,2,3]]}]}"#,
                "steps[0].axis",
                "unknown axis \"w\"",
            ),
            (
                r#"{"steps": [{"axis": "x", "rate_dps": 1, "samples": [[1,2]]}]}"#,
                "steps[0].samples[0]",
                "invalid length 2",
            ),
            (
                r#"{"steps": [{"axis": "x", "rate_dps": 1, "samples": [[1,2,3,4]]}]}"#,
                "steps[0].samples[0]",
                "more than three",
            ),
            (
                r#"{"steps": [{"axis": "x", "rate_dps": 1e999, "samples": [[1,2,3]]}]}"#,
                "steps[0].rate_dps",
                "number out of range",
            ),
            (
                r#"{"steps": [{"axis": "x", "rate_dps": 1, "samples": [[1,2,3]], "temp_c": []}]}"#,
                "steps[0]",
                "`temp_c` has 0 value(s) for 1 sample(s)",
            ),
            (
                r#"{"steps": [{"axis": "x", "rate_dps": 1, "samples": []}]}"#,
                "steps[0]",
                "`samples` is empty",
            ),
            (
                r#"{"steps": [{"axis": "x", "samples": [[1,2,3]]}]}"#,
                "steps[0]",
                "missing field `rate_dps`",
            ),
            (
                r#"{"steps": [{"axis": "x", "rate_dps": 1, "sample": [[1,2,3]]}]}"#,
                "steps[0].sample",
                "unknown field `sample`",
            ),
            (
                r#"{"steps": [{"axis": "x", "rate_dps": 1, "samples": [[1,2,3]], "temp_c": [1]}, {"axis": "x", "rate_dps": 2, "samples": [[1,2,3]]}]}"#,
                "steps[1]",
                "`temp_c` is missing here but given in the first step",
            ),
            (r#"{"steps": []}"#, "steps", "the session has no steps"),
            (
                r#"{"format": "other/2", "steps": []}"#,
                "format",
                "unsupported format",
            ),
            (
                r#"{"format": "gyrocal-session/1"}"#,
                "(root)",
                "missing field `steps`",
            ),
            (
                r#"{"steps": [{"axis": "x", "rate_dps": 1, "samples": [[1,2,3]]}]} x"#,
                "(root)",
                "trailing characters",
            ),
            (
                r#"{"steps": [{"axis": "x", "rate_dps": 1, "samples": [[1,2,3]"#,
                "steps[0].samples",
                "EOF while parsing",
            ),
            ("[1]", "(root)", "invalid type: sequence"),
        ];
        for (text, path, message) in cases {
            let e = err(text);
            assert_eq!(e.json_path(), Some(path), "{text}: {e}");
            assert!(e.to_string().contains(message), "{text}: {e}");
            assert_eq!(e.line(), Some(1), "{text}: {e}");
            assert!(e.column().is_some());
        }
    }

    #[test]
    fn empty_input_is_empty() {
        assert!(matches!(err(""), IngestError::Empty));
        assert!(matches!(err(" \n\t "), IngestError::Empty));
    }
}
