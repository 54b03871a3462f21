//! `geomag export`: a recording as JSON-encoded MCAP with JSON Schemas (for Foxglove), or its
//! field topics (variometer and corrected) as CSV or daily IAGA-2002 files.

use crate::outputs::imagcdf::CdfOptions;
use crate::recording::{self, Recorded};
use anyhow::{bail, Context, Result};
use geomag_formats::iaga2002::{self, IagaHeader, MISSING, NOT_RECORDED};
use geomag_messages::time::Iso;
use geomag_messages::AnyMessage;
use serde_json::{json, Value};
use std::collections::{BTreeMap, HashMap};
use std::fmt::Write as _;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

/// Flags of `geomag export`.
#[derive(Debug, Clone, clap::Args)]
pub struct ExportFlags {
    /// The recording.
    pub file: PathBuf,
    /// json-mcap, csv or iaga2002.
    #[arg(long)]
    pub format: Format,
    /// Output file (json-mcap) or directory (csv, iaga2002).
    #[arg(long)]
    pub out: PathBuf,
    /// Publication date and day coverage of the IAGA-2002 files.
    #[command(flatten)]
    pub publish: crate::outputs::PublishFlags,
}

/// Export formats.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    /// MCAP with message encoding `json` and schema encoding `jsonschema`.
    JsonMcap,
    /// One CSV per field topic.
    Csv,
    /// Daily IAGA-2002 files per field topic.
    Iaga2002,
}

impl std::str::FromStr for Format {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "json-mcap" => Ok(Format::JsonMcap),
            "csv" => Ok(Format::Csv),
            "iaga2002" => Ok(Format::Iaga2002),
            _ => Err(format!(
                "unknown format {s:?} (expected json-mcap, csv or iaga2002)"
            )),
        }
    }
}

/// A JSON Schema describing the shape of a value (numbers may be null: NaN in the source).
fn schema_of(value: &Value) -> Value {
    match value {
        Value::Null | Value::Number(_) => json!({"type": ["number", "null"]}),
        Value::Bool(_) => json!({"type": "boolean"}),
        Value::String(_) => json!({"type": "string"}),
        Value::Array(items) => match items.first() {
            Some(first) => json!({"type": "array", "items": schema_of(first)}),
            None => json!({"type": "array"}),
        },
        Value::Object(fields) => {
            let properties: serde_json::Map<String, Value> = fields
                .iter()
                .map(|(k, v)| (k.clone(), schema_of(v)))
                .collect();
            json!({"type": "object", "properties": properties})
        }
    }
}

fn write_json_mcap(messages: &[Recorded], out: &Path, bar: &indicatif::ProgressBar) -> Result<()> {
    let file =
        std::fs::File::create(out).with_context(|| format!("cannot create {}", out.display()))?;
    let mut writer = mcap::WriteOptions::new()
        .compression(Some(mcap::Compression::Zstd))
        .create(BufWriter::new(file))?;
    let mut channels: HashMap<String, u16> = HashMap::new();
    for (sequence, m) in messages.iter().enumerate() {
        let message = AnyMessage::decode(&m.schema, &m.payload)
            .with_context(|| format!("{} at {}", m.key, Iso(m.log_time_ns)))?;
        let value = serde_json::to_value(&message)?;
        let channel = match channels.get(&m.key) {
            Some(id) => *id,
            None => {
                let mut schema = schema_of(&value);
                schema["title"] = Value::String(m.schema.clone());
                let schema_id = writer.add_schema(
                    &m.schema,
                    "jsonschema",
                    serde_json::to_string(&schema)?.as_bytes(),
                )?;
                let id = writer.add_channel(schema_id, &m.key, "json", &BTreeMap::new())?;
                channels.insert(m.key.clone(), id);
                id
            }
        };
        let header = mcap::records::MessageHeader {
            channel_id: channel,
            sequence: sequence as u32,
            log_time: m.log_time_ns.max(0) as u64,
            publish_time: m.log_time_ns.max(0) as u64,
        };
        writer.write_to_known_channel(&header, &serde_json::to_vec(&value)?)?;
        bar.inc(1);
    }
    writer.finish()?;
    Ok(())
}

/// One row of a field topic: time, three components, F, and extra columns.
struct FieldRow {
    t_ns: i64,
    xyz: [f64; 3],
    f: f64,
    extra: String,
}

/// The field topics of a recording: key → (is corrected, rows).
fn field_topics(
    messages: &[Recorded],
    bar: &indicatif::ProgressBar,
) -> Result<BTreeMap<String, (bool, Vec<FieldRow>)>> {
    let mut topics: BTreeMap<String, (bool, Vec<FieldRow>)> = BTreeMap::new();
    for m in messages {
        bar.inc(1);
        match AnyMessage::decode(&m.schema, &m.payload)? {
            AnyMessage::VariometerBatch(b) => {
                let rows = &mut topics.entry(m.key.clone()).or_insert((false, Vec::new())).1;
                rows.extend(b.samples.iter().map(|s| FieldRow {
                    t_ns: s.t_ns,
                    xyz: s.uvw,
                    f: s.f,
                    extra: String::new(),
                }));
            }
            AnyMessage::CorrectedBatch(b) => {
                let rows = &mut topics.entry(m.key.clone()).or_insert((true, Vec::new())).1;
                rows.extend(b.samples.iter().map(|s| FieldRow {
                    t_ns: s.t_ns,
                    xyz: s.xyz,
                    f: s.f,
                    extra: format!(",{},{},{}", b.matrix_seq, b.stale, s.extrapolated),
                }));
            }
            _ => {}
        }
    }
    for (_, rows) in topics.values_mut() {
        rows.sort_by_key(|r| r.t_ns);
    }
    Ok(topics)
}

fn file_stem(key: &str) -> String {
    key.replace('/', "_")
}

fn write_csv(topics: &BTreeMap<String, (bool, Vec<FieldRow>)>, dir: &Path) -> Result<Vec<PathBuf>> {
    let mut written = Vec::new();
    for (key, (corrected, rows)) in topics {
        let mut out = String::from(if *corrected {
            "time,x,y,z,f,matrix_seq,stale,extrapolated\n"
        } else {
            "time,u,v,w,f\n"
        });
        let v = crate::outputs::csv_number;
        for r in rows {
            let _ = writeln!(
                out,
                "{},{},{},{},{}{}",
                Iso(r.t_ns),
                v(r.xyz[0]),
                v(r.xyz[1]),
                v(r.xyz[2]),
                v(r.f),
                r.extra
            );
        }
        let path = dir.join(format!("{}.csv", file_stem(key)));
        std::fs::write(&path, out).with_context(|| format!("cannot write {}", path.display()))?;
        written.push(path);
    }
    Ok(written)
}

fn write_iaga(
    topics: &BTreeMap<String, (bool, Vec<FieldRow>)>,
    dir: &Path,
    options: &CdfOptions,
) -> Result<Vec<PathBuf>> {
    let mut written = Vec::new();
    for (key, (corrected, rows)) in topics {
        let station = key
            .split('/')
            .nth(1)
            .unwrap_or(crate::inputs::files::UNKNOWN_STATION)
            .to_string();
        let interval = rows
            .windows(2)
            .map(|w| w[1].t_ns - w[0].t_ns)
            .min()
            .unwrap_or(1_000_000_000);
        // Variometer U, V, W are north, east, down: written as HEZ, the order the reader maps back.
        let (elements, data_type) = if *corrected {
            (["X", "Y", "Z", "F"], "provisional")
        } else {
            (["H", "E", "Z", "F"], "variation")
        };
        let interval_text = iaga2002::interval_text(interval);
        let fields: Vec<(String, String)> = [
            ("Format", "IAGA-2002".to_string()),
            ("Source of Data", "geomag recording".to_string()),
            ("Station Name", station.clone()),
            ("IAGA Code", station.clone()),
            ("Geodetic Latitude", String::new()),
            ("Geodetic Longitude", String::new()),
            ("Elevation", String::new()),
            ("Reported", elements.concat()),
            (
                "Sensor Orientation",
                if *corrected {
                    "XYZ".to_string()
                } else {
                    "UVW".to_string()
                },
            ),
            ("Digital Sampling", iaga2002::sampling_text(interval)),
            ("Data Interval Type", interval_text),
            ("Data Type", data_type.to_string()),
        ]
        .into_iter()
        .map(|(k, v)| (k.to_string(), v))
        .collect();
        let header = IagaHeader {
            fields,
            comments: vec![format!("Exported from topic {key}")],
            station: station.clone(),
            elements: elements.map(String::from),
        }
        .with_publication_date(options.publication_date_ns);
        let has_f = rows.iter().any(|r| r.f.is_finite());
        let fills = [
            MISSING,
            MISSING,
            MISSING,
            if has_f { MISSING } else { NOT_RECORDED },
        ];
        let times: Vec<i64> = rows.iter().map(|r| r.t_ns).collect();
        for (day_start, range) in iaga2002::utc_days(&times) {
            // Every sample of the day, 99999.00 where the recording has none.
            let (day_times, on) =
                iaga2002::day_grid(&times, range, day_start, interval, options.partial_days);
            let values: Vec<[f64; 4]> = on
                .iter()
                .map(|k| {
                    k.map_or([f64::NAN; 4], |k| {
                        let r = &rows[k];
                        [r.xyz[0], r.xyz[1], r.xyz[2], r.f]
                    })
                })
                .collect();
            let sub = dir.join(file_stem(key));
            std::fs::create_dir_all(&sub)
                .with_context(|| format!("cannot create {}", sub.display()))?;
            let (name, header) = geomag_formats::iaga2002::day_file(
                &header,
                day_start,
                &day_times,
                if *corrected { 'p' } else { 'v' },
                interval,
            );
            let path = sub.join(name);
            std::fs::write(&path, iaga2002::write(&header, &day_times, &values, fills))
                .with_context(|| format!("cannot write {}", path.display()))?;
            written.push(path);
        }
    }
    Ok(written)
}

/// Exports a recording. `out` is a file for `json-mcap`, a directory otherwise.
///
/// # Errors
/// The recording cannot be read, or an output cannot be written.
pub fn export(
    file: &Path,
    format: Format,
    out: &Path,
    options: &CdfOptions,
) -> Result<Vec<PathBuf>> {
    let messages = recording::read(file)?;
    let bar = crate::progress::bar(messages.len() as u64, "export", "messages");
    match format {
        Format::JsonMcap => {
            write_json_mcap(&messages, out, &bar)?;
            bar.finish_and_clear();
            Ok(vec![out.to_path_buf()])
        }
        Format::Csv | Format::Iaga2002 => {
            let topics = field_topics(&messages, &bar)?;
            bar.finish_and_clear();
            if topics.is_empty() {
                bail!(
                    "{}: no field topic (variometer or corrected) to export",
                    file.display()
                );
            }
            std::fs::create_dir_all(out)
                .with_context(|| format!("cannot create {}", out.display()))?;
            if format == Format::Csv {
                write_csv(&topics, out)
            } else {
                write_iaga(&topics, out, options)
            }
        }
    }
}
