//! The sessions the benchmarks replay, generated at bench time.
//!
//! - [`write_replay_session`]: the paper's simulated case study stretched to any number of days
//!   at 1 Hz, written as an MCAP recording of the input topics (what `geomag replay` reads).
//! - [`SparseStation`]: one station whose 4-day window is filled with spot pairs without
//!   4 days of samples: each spot comes with only the two variometer samples around it (the
//!   node's pairing needs no more), and the next spot's samples make it due.

use anyhow::{Context, Result};
use geomag::recording::McapFile;
use geomag_calibration::feed::{batches, merged, Record};
use geomag_messages::time::{NANOS_PER_DAY, NANOS_PER_MINUTE, NANOS_PER_SECOND};
use geomag_messages::{codec, AbsoluteSpot, Message, VariometerBatch, VariometerSample};
use std::collections::BTreeMap;
use std::path::Path;

/// Station, sensor and instrument ids of the replayed session.
pub const STATION: &str = "DOU";
/// Variometer id.
pub const SENSOR: &str = "LEMI025";
/// Absolute instrument id.
pub const INSTRUMENT: &str = "AUTODIF";

/// What a generated session holds.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SessionCounts {
    /// Variometer samples.
    pub samples: u64,
    /// Variometer batches (messages).
    pub batches: u64,
    /// Spot messages.
    pub spots: u64,
    /// Payload bytes of all messages.
    pub bytes: u64,
}

impl SessionCounts {
    /// Messages in the session.
    pub fn messages(&self) -> u64 {
        self.batches + self.spots
    }
}

/// The records of the simulated case study over `days` days at 1 Hz, in data-time order,
/// `batch` samples per variometer message.
pub fn records(days: f64, batch: usize) -> impl Iterator<Item = Record> {
    let mut scenario = geomag::inputs::sources::scenario(1, STATION, SENSOR, INSTRUMENT);
    scenario.duration_ns = (days * NANOS_PER_DAY as f64).round() as i64;
    let spots = scenario.spots();
    let samples: Vec<VariometerSample> = scenario.variometer_samples().collect();
    merged(batches(samples, batch, STATION, SENSOR), spots)
}

/// Writes the session of [`records`] to `path` as a recording of the input topics, the way
/// `geomag record` writes them (log time = the instant a message describes).
///
/// # Errors
/// The file cannot be written.
pub fn write_replay_session(path: &Path, days: f64, batch: usize) -> Result<SessionCounts> {
    let mut metadata = BTreeMap::new();
    metadata.insert("stations".to_string(), STATION.to_string());
    metadata.insert(
        "configuration".to_string(),
        format!("simulated paper case, {days} days at 1 Hz, {batch} samples per batch"),
    );
    let mut file = McapFile::create(path, &metadata)?;
    let mut counts = SessionCounts::default();
    let mut buffer = Vec::new();
    for record in records(days, batch) {
        buffer.clear();
        match &record {
            Record::Variometer(b) => {
                codec::encode_into(b, &mut buffer)?;
                file.write(
                    &b.topic().key(),
                    &VariometerBatch::schema(),
                    b.log_time_ns(),
                    0,
                    &buffer,
                )?;
                counts.batches += 1;
                counts.samples += b.samples.len() as u64;
            }
            Record::Spot(s) => {
                codec::encode_into(s, &mut buffer)?;
                file.write(
                    &s.topic().key(),
                    &AbsoluteSpot::schema(),
                    s.log_time_ns(),
                    0,
                    &buffer,
                )?;
                counts.spots += 1;
            }
            Record::Event(_) => {}
        }
        counts.bytes += buffer.len() as u64;
    }
    file.finish()
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(counts)
}

/// The id of station `index` of a many-station benchmark.
pub fn station_id(index: usize) -> String {
    format!("S{index:04}")
}

/// First instant of the sparse sessions: 2025-06-01T00:00:00Z.
pub const SPARSE_START_NS: i64 = 1_748_736_000 * NANOS_PER_SECOND;
/// Spot interval of the sparse sessions (AutoDIF every 30 min).
pub const SPOT_INTERVAL_NS: i64 = 30 * NANOS_PER_MINUTE;

fn splitmix(mut x: u64) -> u64 {
    x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    x ^ (x >> 31)
}

/// A uniform draw in [−1, 1) from `(a, b, c)`.
fn noise(a: u64, b: u64, c: u64) -> f64 {
    let h = splitmix(a ^ splitmix(b ^ splitmix(c)));
    (h >> 11) as f64 / (1u64 << 52) as f64 - 1.0
}

/// One station of a many-station benchmark: a slightly rotated, mis-scaled variometer, a field
/// that varies by tens of nT over a day, and spots every 30 min with sub-nT scatter. Every
/// message is computed on demand from `(station, index)`: the generator holds no session.
#[derive(Debug, Clone)]
pub struct SparseStation {
    /// Station index (its id is [`station_id`]).
    pub index: usize,
    id: String,
    matrix: [[f64; 3]; 3],
    offset: [f64; 3],
}

impl SparseStation {
    /// Station `index`.
    pub fn new(index: usize) -> SparseStation {
        let i = index as u64;
        let d = |c: u64| 0.02 * noise(i, 1, c);
        SparseStation {
            index,
            id: station_id(index),
            matrix: [
                [1.01 + d(0), 0.03 + d(1), -0.02 + d(2)],
                [-0.03 + d(3), 0.99 + d(4), 0.01 + d(5)],
                [0.02 + d(6), -0.01 + d(7), 1.005 + d(8)],
            ],
            offset: [20.0, -5.0, 12.0],
        }
    }

    /// The station id.
    pub fn id(&self) -> &str {
        &self.id
    }

    /// Variometer reading (U, V, W in nT) at `t_ns`.
    pub fn uvw(&self, t_ns: i64) -> [f64; 3] {
        let day = (t_ns - SPARSE_START_NS) as f64 / NANOS_PER_DAY as f64;
        let phase = 2.0 * std::f64::consts::PI * day;
        let slow = 2.0 * std::f64::consts::PI * day / 3.7;
        [
            21_000.0 + 25.0 * phase.sin() + 40.0 * slow.sin(),
            -1_500.0 + 42.0 * phase.cos() + 30.0 * slow.cos(),
            43_800.0 + 19.0 * (phase + 1.0).sin() + 35.0 * (2.0 * slow).sin(),
        ]
    }

    /// A variometer sample at `t_ns`.
    pub fn sample(&self, t_ns: i64) -> VariometerSample {
        VariometerSample {
            t_ns,
            uvw: self.uvw(t_ns),
            f: f64::NAN,
            temperature_c: f64::NAN,
            temperature_electronics_c: f64::NAN,
        }
    }

    /// Instant of spot `k`: every 30 min with up to 20 s of jitter, never on a whole second.
    pub fn spot_time(&self, k: u64) -> i64 {
        let jitter = ((noise(self.index as u64, 2, k) + 1.0) * 10.0 * 1e9) as i64;
        SPARSE_START_NS + k as i64 * SPOT_INTERVAL_NS + 5 * NANOS_PER_MINUTE + jitter + 500_000_000
    }

    /// Spot `k`: the calibrated field at its instant plus 0.3 nT of scatter.
    pub fn spot(&self, k: u64) -> AbsoluteSpot {
        let t_ns = self.spot_time(k);
        let v = self.uvw(t_ns);
        let xyz = [0, 1, 2].map(|c| {
            let m = self.matrix[c];
            m[0] * v[0]
                + m[1] * v[1]
                + m[2] * v[2]
                + self.offset[c]
                + 0.3 * noise(self.index as u64, 3 + c as u64, k)
        });
        AbsoluteSpot::new(&self.id, INSTRUMENT, t_ns, xyz)
    }

    /// The two whole-second samples around spot `k`.
    pub fn around_spot(&self, k: u64) -> VariometerBatch {
        let t = self.spot_time(k);
        let before = t - t.rem_euclid(NANOS_PER_SECOND);
        self.batch(&[before, before + NANOS_PER_SECOND])
    }

    /// A batch of samples at the given instants.
    pub fn batch(&self, times_ns: &[i64]) -> VariometerBatch {
        VariometerBatch {
            station: self.id.clone(),
            sensor: SENSOR.to_string(),
            samples: times_ns.iter().map(|t| self.sample(*t)).collect(),
        }
    }

    /// The records that fill the window with spots `0..count`: each spot, then the two
    /// samples around it (which make the previous spot due), then one sample past the last
    /// spot's lateness so that every spot has been fitted.
    pub fn fill(&self, count: u64) -> impl Iterator<Item = Record> + '_ {
        (0..count)
            .flat_map(move |k| {
                [
                    Record::Spot(self.spot(k)),
                    Record::Variometer(self.around_spot(k)),
                ]
            })
            .chain(std::iter::once(Record::Variometer(
                self.batch(&[self.after_fill(count)]),
            )))
    }

    /// The whole second at which the last spot of a fill of `count` spots is due (16 min
    /// after it).
    pub fn after_fill(&self, count: u64) -> i64 {
        let t = self.spot_time(count.saturating_sub(1)) + 16 * NANOS_PER_MINUTE;
        t - t.rem_euclid(NANOS_PER_SECOND)
    }
}

/// Spots that fill a window of `days` at one every 30 min, plus a quarter day so that the
/// window has been trimmed (the steady state).
pub const fn full_window_spots(days: u64) -> u64 {
    days * 48 + 12
}

/// Spots in a full 4-day window (the default window) plus a quarter day.
pub const FULL_WINDOW_SPOTS: u64 = full_window_spots(4);

#[cfg(test)]
mod tests {
    use super::*;
    use geomag_calibration::{Calibrator, CalibratorSettings, Output};
    use geomag_messages::Model;

    #[test]
    fn a_sparse_fill_gives_a_full_model_on_a_full_window() {
        let station = SparseStation::new(7);
        let mut node = Calibrator::new(CalibratorSettings::default());
        let mut out = Vec::new();
        for record in station.fill(FULL_WINDOW_SPOTS) {
            node.on_record(record, &mut out);
        }
        let stats = node.stats();
        assert_eq!(stats.spots, FULL_WINDOW_SPOTS);
        assert_eq!(stats.spots_uncovered, 0);
        assert_eq!(stats.matrices, FULL_WINDOW_SPOTS);
        let m = node.current_matrix(station.id(), SENSOR).expect("a matrix");
        assert_eq!(m.model, Model::Full);
        // The window holds 4 days of spots (192, one per 30 min), not the whole fill.
        assert!((190..=193).contains(&m.spots_used), "{}", m.spots_used);
        for (i, row) in m.matrix.iter().enumerate() {
            for (j, a) in row.iter().enumerate() {
                assert!((a - station.matrix[i][j]).abs() < 5e-3, "{i}{j}: {a}");
            }
        }
        assert!(out.iter().any(|o| matches!(o, Output::Matrix(_))));
    }

    #[test]
    fn replay_session_counts_match_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("s.mcap");
        let counts = write_replay_session(&path, 0.25, 60).unwrap();
        assert_eq!(counts.samples, 6 * 3600);
        assert_eq!(counts.batches, 6 * 60);
        assert_eq!(counts.spots, 12);
        let read = geomag::recording::read(&path).unwrap();
        assert_eq!(read.len() as u64, counts.messages());
        assert_eq!(
            read.iter().map(|m| m.payload.len() as u64).sum::<u64>(),
            counts.bytes
        );
    }
}
