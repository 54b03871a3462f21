//! A seeded, deterministic observatory: the true field, a misoriented variometer, an ideal
//! reference variometer beside it, and AutoDIF-like spot values.
//!
//! The true field is `main + secular trend + daily variation + storms + pulsations`, a smooth
//! function of time; the variometer reads `v = M⁻¹·(B − o(t)) + noise` where `(M, o)` is the
//! calibration the fit must recover (`o` may drift and jump). Every random draw is a pure
//! function of the seed and the sample index (a counter-based generator), so any sample can be
//! produced on its own and every run of a scenario gives the same bits.

use crate::decompose::{compose, rx, ry, rz};
use crate::feed::{batches, merged, Record};
use crate::fit::SpotPair;
use crate::pairing::interpolate;
use geomag_messages::time::{NANOS_PER_DAY, NANOS_PER_HOUR, NANOS_PER_MINUTE, NANOS_PER_SECOND};
use geomag_messages::{AbsoluteSpot, Decomposition, VariometerSample};
use nalgebra::{Matrix3, Vector3};
use std::f64::consts::TAU;

/// SplitMix64: the mixing function behind the counter-based draws.
fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// A uniform draw in [0, 1) that depends only on `(seed, stream, index)`.
fn uniform(seed: u64, stream: u64, index: u64) -> f64 {
    let h = mix(mix(seed ^ mix(stream)) ^ index);
    (h >> 11) as f64 / (1u64 << 53) as f64
}

/// A standard normal draw that depends only on `(seed, stream, index)` (Box–Muller).
pub(crate) fn normal(seed: u64, stream: u64, index: u64) -> f64 {
    let u1 = uniform(seed, stream, 2 * index).max(f64::MIN_POSITIVE);
    let u2 = uniform(seed, stream, 2 * index + 1);
    (-2.0 * u1.ln()).sqrt() * (TAU * u2).cos()
}

/// A small sequential generator for scenario parameters.
#[derive(Debug, Clone)]
pub struct Draws {
    seed: u64,
    stream: u64,
    next: u64,
}

impl Draws {
    /// Draws for `seed` on a named stream.
    pub fn new(seed: u64, stream: u64) -> Draws {
        Draws {
            seed,
            stream,
            next: 0,
        }
    }
    /// Uniform in `[lo, hi)`.
    pub fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        self.next += 1;
        lo + (hi - lo) * uniform(self.seed, self.stream, self.next)
    }
}

/// A geomagnetic storm: sudden commencement, main phase, exponential recovery.
#[derive(Debug, Clone, PartialEq)]
pub struct Storm {
    /// Onset (ns since the epoch).
    pub onset_ns: i64,
    /// Depth of the main phase in X (nT, positive = decrease).
    pub depth_nt: f64,
    /// e-folding time of the recovery (hours).
    pub recovery_hours: f64,
}

impl Storm {
    fn disturbance(&self, t_ns: i64) -> [f64; 3] {
        if t_ns < self.onset_ns {
            return [0.0; 3];
        }
        let hours = (t_ns - self.onset_ns) as f64 / NANOS_PER_HOUR as f64;
        let commencement = 0.15 * self.depth_nt * (-hours / 0.5).exp();
        let recovery = (-hours / self.recovery_hours).exp();
        let main = -self.depth_nt * (1.0 - (-hours / 2.0).exp()) * recovery;
        // Y and Z get shapes of their own, so that the three components are not collinear.
        let bay = 0.4 * self.depth_nt * (TAU * hours / 5.0).sin() * (-hours / 8.0).exp();
        let slow = -0.35 * self.depth_nt * (1.0 - (-hours / 6.0).exp()) * recovery;
        let wobble = 0.25 * self.depth_nt * (TAU * hours / 0.7).sin() * (-hours / 6.0).exp();
        let wobble_z =
            0.15 * self.depth_nt * (TAU * hours / 1.1 + 1.0).sin() * (-hours / 5.0).exp();
        [commencement + main, bay + wobble, -slow + wobble_z]
    }
}

/// A pulsation: one sinusoid per component with its own amplitude and phase.
#[derive(Debug, Clone, PartialEq)]
pub struct Pulsation {
    /// Period (s).
    pub period_s: f64,
    /// Amplitude per X, Y, Z (nT).
    pub amplitude_nt: [f64; 3],
    /// Phase per X, Y, Z (rad).
    pub phase: [f64; 3],
}

/// The true field at the observatory.
#[derive(Debug, Clone, PartialEq)]
pub struct FieldModel {
    /// X, Y, Z of the main field at the start (nT).
    pub main_nt: [f64; 3],
    /// Secular variation (nT per year).
    pub secular_nt_per_year: [f64; 3],
    /// Amplitude of the daily (Sq) variation per component (nT).
    pub daily_amplitude_nt: [f64; 3],
    /// Storms.
    pub storms: Vec<Storm>,
    /// Pulsations and other irregular variations.
    pub pulsations: Vec<Pulsation>,
}

impl FieldModel {
    /// X, Y, Z (nT) at `t_ns`, with `start_ns` the origin of the secular trend.
    pub fn at(&self, start_ns: i64, t_ns: i64) -> [f64; 3] {
        let years = (t_ns - start_ns) as f64 / (365.25 * NANOS_PER_DAY as f64);
        let day_phase = TAU * (t_ns.rem_euclid(NANOS_PER_DAY) as f64 / NANOS_PER_DAY as f64);
        let seconds = (t_ns - start_ns) as f64 / NANOS_PER_SECOND as f64;
        // Sq: a daytime bay in X and Z, a swing in Y, with a second harmonic.
        let sq = [
            -self.daily_amplitude_nt[0]
                * ((day_phase - 0.1).cos().max(-0.2) + 0.2 * (2.0 * day_phase).sin()),
            self.daily_amplitude_nt[1]
                * ((day_phase + 0.6).sin() + 0.3 * (2.0 * day_phase + 1.0).cos()),
            -self.daily_amplitude_nt[2]
                * ((day_phase + 0.4).cos().max(-0.3) + 0.25 * (2.0 * day_phase + 2.0).sin()),
        ];
        let mut b = [0.0; 3];
        for c in 0..3 {
            b[c] = self.main_nt[c] + self.secular_nt_per_year[c] * years + sq[c];
        }
        for storm in &self.storms {
            let d = storm.disturbance(t_ns);
            for c in 0..3 {
                b[c] += d[c];
            }
        }
        for p in &self.pulsations {
            for c in 0..3 {
                b[c] += p.amplitude_nt[c] * (TAU * seconds / p.period_s + p.phase[c]).sin();
            }
        }
        b
    }
}

/// The variometer: its true calibration and its imperfections.
#[derive(Debug, Clone, PartialEq)]
pub struct VariometerModel {
    /// True calibration matrix M: B = M·v + o.
    pub matrix: [[f64; 3]; 3],
    /// True offsets o at the start (nT).
    pub offset_nt: [f64; 3],
    /// White noise per component (nT, 1 σ).
    pub noise_nt: f64,
    /// Linear drift of the offsets (nT per day).
    pub drift_nt_per_day: [f64; 3],
    /// Steps of the offsets: `(time, step)`.
    pub jumps: Vec<(i64, [f64; 3])>,
    /// Scalar magnetometer beside it: F is reported (with this pier difference, nT).
    pub f_pier_difference_nt: Option<f64>,
    /// A slowly developing tilt of the sensor, if any.
    pub tilt: Option<Tilt>,
    /// From this instant on, the true calibration matrix is this one (a gain or orientation
    /// change of the instrument).
    pub matrix_change: Option<(i64, [[f64; 3]; 3])>,
    /// The variometer's temperatures and what they do to its output, if any.
    pub temperature: Option<TemperatureModel>,
}

/// How one temperature evolves: a diurnal cycle, a trend, and AR(1) noise.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TemperatureCycle {
    /// Mean at the start (°C).
    pub mean_c: f64,
    /// Half the diurnal range (°C).
    pub diurnal_amplitude_c: f64,
    /// Hour of the day (UTC) of the diurnal maximum.
    pub warmest_hour: f64,
    /// Trend (°C per day): a hut whose heating fails.
    pub trend_c_per_day: f64,
    /// SD of the AR(1) noise (°C).
    pub noise_sd_c: f64,
    /// Its correlation time (hours).
    pub noise_hours: f64,
}

/// The variometer's temperatures, read every `interval_ns`, and their effect: it reads
/// `M⁻¹·(B − o − κ·(T − T0))`, so that the calibration `x = M·u + o + κ·(T − T0)` holds.
#[derive(Debug, Clone, PartialEq)]
pub struct TemperatureModel {
    /// Interval of the readings: samples between them carry no temperature.
    pub interval_ns: i64,
    /// The readings from the session's start, sensor and electronics (°C; NaN: not recorded).
    pub readings: Vec<[f64; 2]>,
    /// κ per component X, Y, Z and temperature (nT/°C).
    pub coefficient: [[f64; 2]; 3],
    /// T0 per temperature (°C).
    pub nominal_c: [f64; 2],
}

impl TemperatureModel {
    /// The readings of `cycles` (sensor, electronics; `None`: not recorded) over a session of
    /// `duration_ns` from `start_ns`, with the coefficients `coefficient` (nT/°C); the AR(1)
    /// noise drawn from `seed`.
    pub fn new(
        seed: u64,
        start_ns: i64,
        duration_ns: i64,
        interval_ns: i64,
        cycles: [Option<TemperatureCycle>; 2],
        coefficient: [[f64; 2]; 3],
    ) -> TemperatureModel {
        let count = (duration_ns / interval_ns + 2) as usize;
        let mut noise = [0.0; 2];
        let readings = (0..count)
            .map(|i| {
                let t_ns = start_ns + i as i64 * interval_ns;
                let days = (t_ns - start_ns) as f64 / NANOS_PER_DAY as f64;
                let hour = (t_ns.rem_euclid(NANOS_PER_DAY)) as f64 / NANOS_PER_HOUR as f64;
                [0, 1].map(|j| {
                    let Some(c) = cycles[j] else {
                        return f64::NAN;
                    };
                    let phi =
                        (-(interval_ns as f64) / (c.noise_hours * NANOS_PER_HOUR as f64)).exp();
                    let white = normal(seed, STREAM_TEMPERATURE + j as u64, i as u64);
                    noise[j] = if i == 0 {
                        c.noise_sd_c * white
                    } else {
                        phi * noise[j] + (1.0 - phi * phi).sqrt() * c.noise_sd_c * white
                    };
                    c.mean_c
                        + c.diurnal_amplitude_c * (TAU * (hour - c.warmest_hour) / 24.0).cos()
                        + c.trend_c_per_day * days
                        + noise[j]
                })
            })
            .collect();
        TemperatureModel {
            interval_ns,
            readings,
            coefficient,
            nominal_c: cycles.map(|c| c.map_or(0.0, |c| c.mean_c)),
        }
    }

    /// The temperatures at `t_ns` (°C), between readings linearly.
    pub fn at(&self, start_ns: i64, t_ns: i64) -> [f64; 2] {
        let offset = (t_ns - start_ns).max(0);
        let i = ((offset / self.interval_ns) as usize).min(self.readings.len() - 2);
        let f = (offset - i as i64 * self.interval_ns) as f64 / self.interval_ns as f64;
        [0, 1].map(|j| self.readings[i][j] + f * (self.readings[i + 1][j] - self.readings[i][j]))
    }

    /// The reading at `t_ns`: the temperatures when a reading falls there, else NaN.
    pub fn reading(&self, start_ns: i64, t_ns: i64) -> [f64; 2] {
        let offset = t_ns - start_ns;
        if offset < 0 || offset % self.interval_ns != 0 {
            return [f64::NAN; 2];
        }
        self.readings
            .get((offset / self.interval_ns) as usize)
            .copied()
            .unwrap_or([f64::NAN; 2])
    }

    /// What the temperatures add to X, Y, Z at `t_ns`: κ·(T − T0) (nT).
    pub fn effect(&self, start_ns: i64, t_ns: i64) -> [f64; 3] {
        let t = self.at(start_ns, t_ns);
        [0, 1, 2].map(|k| {
            (0..2)
                .filter(|j| t[*j].is_finite())
                .map(|j| self.coefficient[k][j] * (t[j] - self.nominal_c[j]))
                .sum()
        })
    }
}

/// The sensor tilting at a constant rate from an instant on: it then sees the whole field
/// rotated by the growing angle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tilt {
    /// When it starts.
    pub start_ns: i64,
    /// Axis of the rotation: 0 = about north (X), 1 = about east (Y), 2 = about down (Z).
    pub axis: usize,
    /// Rate (degrees per day).
    pub rate_deg_per_day: f64,
}

impl Tilt {
    /// The field the tilted sensor sees: `Rᵀ(θ)·b`, θ the angle reached at `t_ns`.
    pub fn seen(&self, t_ns: i64, b: Vector3<f64>) -> Vector3<f64> {
        let days = (t_ns - self.start_ns).max(0) as f64 / NANOS_PER_DAY as f64;
        let angle = (self.rate_deg_per_day * days).to_radians();
        let r = match self.axis {
            0 => rx(angle),
            1 => ry(angle),
            _ => rz(angle),
        };
        r.transpose() * b
    }
}

impl VariometerModel {
    /// The true offsets at `t_ns`.
    pub fn offset_at(&self, start_ns: i64, t_ns: i64) -> [f64; 3] {
        let days = (t_ns - start_ns) as f64 / NANOS_PER_DAY as f64;
        let mut o = [0, 1, 2].map(|c| self.offset_nt[c] + self.drift_nt_per_day[c] * days);
        for (at, step) in &self.jumps {
            if t_ns >= *at {
                for c in 0..3 {
                    o[c] += step[c];
                }
            }
        }
        o
    }
}

/// AutoDIF-like spot values.
#[derive(Debug, Clone, PartialEq)]
pub struct SpotModel {
    /// Interval between sets.
    pub interval_ns: i64,
    /// Offset of the first set from the start.
    pub first_ns: i64,
    /// Random extra delay of each set, uniform in `[0, jitter)`, giving fractional seconds.
    pub jitter_ns: i64,
    /// Noise per X, Y, Z (nT, 1 σ).
    pub noise_nt: [f64; 3],
    /// Blunders: `(set index, error added)`.
    pub blunders: Vec<(usize, [f64; 3])>,
    /// Report the noise levels as the spots' sigma.
    pub report_sigma: bool,
}

/// A whole simulated session.
#[derive(Debug, Clone, PartialEq)]
pub struct Scenario {
    /// Seed of every random draw.
    pub seed: u64,
    /// Station id.
    pub station: String,
    /// Variometer id.
    pub sensor: String,
    /// Absolute instrument id.
    pub instrument: String,
    /// First sample time.
    pub start_ns: i64,
    /// Length of the session.
    pub duration_ns: i64,
    /// Sample interval of the variometers.
    pub sample_interval_ns: i64,
    /// The true field.
    pub field: FieldModel,
    /// The variometer under calibration.
    pub variometer: VariometerModel,
    /// The absolute measurements.
    pub spots: SpotModel,
}

const STREAM_PARAMETERS: u64 = 1;
const STREAM_VARIOMETER: u64 = 2;
const STREAM_REFERENCE: u64 = 3;
const STREAM_SPOT_TIME: u64 = 4;
const STREAM_SPOT_NOISE: u64 = 5;
const STREAM_F: u64 = 6;
const STREAM_TEMPERATURE: u64 = 7;

impl Scenario {
    /// The paper's case study: 4 days at 1 Hz from 2025-06-01, a strongly misoriented
    /// LEMI-025-like variometer (tilts of 2–3°, 15° of azimuth, scale errors of a few percent),
    /// a storm on the second day, AutoDIF sets every 30 min with the Dourbes scatter.
    pub fn paper_case(seed: u64) -> Scenario {
        let decomposition = Decomposition {
            scale: [1.021, 0.987, 1.012],
            alpha_deg: 2.3,
            beta_deg: -3.1,
            gamma_deg: 15.0,
            non_orthogonality_deg: [0.15, -0.08, 0.12],
            reflection: false,
        };
        Scenario::with_variometer(seed, compose(&decomposition))
    }

    /// A session with a random instrument: rotations up to ±30° about each axis, scale factors
    /// 0.9–1.1, non-orthogonality up to 1°, and a storm of random depth.
    pub fn random_case(seed: u64) -> Scenario {
        let mut d = Draws::new(seed, STREAM_PARAMETERS);
        let decomposition = Decomposition {
            scale: [
                d.uniform(0.9, 1.1),
                d.uniform(0.9, 1.1),
                d.uniform(0.9, 1.1),
            ],
            alpha_deg: d.uniform(-30.0, 30.0),
            beta_deg: d.uniform(-30.0, 30.0),
            gamma_deg: d.uniform(-30.0, 30.0),
            non_orthogonality_deg: [
                d.uniform(-1.0, 1.0),
                d.uniform(-1.0, 1.0),
                d.uniform(-1.0, 1.0),
            ],
            reflection: false,
        };
        let mut scenario = Scenario::with_variometer(seed, compose(&decomposition));
        let depth = d.uniform(60.0, 300.0);
        let onset = scenario.start_ns + (d.uniform(0.5, 2.5) * NANOS_PER_DAY as f64) as i64;
        scenario.field.storms = vec![Storm {
            onset_ns: onset,
            depth_nt: depth,
            recovery_hours: d.uniform(8.0, 30.0),
        }];
        scenario
    }

    fn with_variometer(seed: u64, matrix: [[f64; 3]; 3]) -> Scenario {
        let start_ns = 1_748_736_000 * NANOS_PER_SECOND; // 2025-06-01T00:00:00Z
        let mut d = Draws::new(seed, STREAM_PARAMETERS ^ 0xABCD);
        let pulsations = (0..6)
            .map(|k| Pulsation {
                period_s: 120.0 * 2.2f64.powi(k),
                amplitude_nt: [
                    d.uniform(0.5, 3.0),
                    d.uniform(0.5, 3.0),
                    d.uniform(0.3, 1.5),
                ],
                phase: [
                    d.uniform(0.0, TAU),
                    d.uniform(0.0, TAU),
                    d.uniform(0.0, TAU),
                ],
            })
            .collect();
        Scenario {
            seed,
            station: "SIM".to_string(),
            sensor: "LEMI025".to_string(),
            instrument: "autodif".to_string(),
            start_ns,
            duration_ns: 4 * NANOS_PER_DAY,
            sample_interval_ns: NANOS_PER_SECOND,
            field: FieldModel {
                main_nt: [20_171.0, 586.0, 44_394.0],
                secular_nt_per_year: [15.0, 40.0, 30.0],
                daily_amplitude_nt: [20.0, 18.0, 10.0],
                storms: vec![Storm {
                    onset_ns: start_ns + 30 * NANOS_PER_HOUR,
                    depth_nt: 150.0,
                    recovery_hours: 16.0,
                }],
                pulsations,
            },
            variometer: VariometerModel {
                matrix,
                offset_nt: [20_102.4, 655.2, 44_377.8],
                noise_nt: 0.01,
                drift_nt_per_day: [0.0; 3],
                jumps: Vec::new(),
                f_pier_difference_nt: Some(0.0),
                tilt: None,
                matrix_change: None,
                temperature: None,
            },
            spots: SpotModel {
                interval_ns: 30 * NANOS_PER_MINUTE,
                first_ns: 11 * NANOS_PER_MINUTE,
                jitter_ns: 20 * NANOS_PER_SECOND,
                noise_nt: [0.3, 1.0, 0.15],
                blunders: Vec::new(),
                report_sigma: false,
            },
        }
    }

    /// Number of variometer samples in the session.
    pub fn sample_count(&self) -> u64 {
        (self.duration_ns / self.sample_interval_ns) as u64
    }

    /// Time of sample `k`.
    pub fn sample_time(&self, k: u64) -> i64 {
        self.start_ns + k as i64 * self.sample_interval_ns
    }

    /// The true field at `t_ns`.
    pub fn true_field(&self, t_ns: i64) -> [f64; 3] {
        self.field.at(self.start_ns, t_ns)
    }

    fn inverse_matrix(&self) -> Matrix3<f64> {
        let m = Matrix3::from_fn(|i, j| self.variometer.matrix[i][j]);
        m.try_inverse()
            .expect("the simulated calibration matrix is invertible")
    }

    fn reading(&self, inverse: &Matrix3<f64>, k: u64) -> VariometerSample {
        let t_ns = self.sample_time(k);
        let b = Vector3::from(self.true_field(t_ns));
        let mut o = Vector3::from(self.variometer.offset_at(self.start_ns, t_ns));
        let temperature = match &self.variometer.temperature {
            Some(model) => {
                o += Vector3::from(model.effect(self.start_ns, t_ns));
                model.reading(self.start_ns, t_ns)
            }
            None => [f64::NAN; 2],
        };
        let seen = self.variometer.tilt.map_or(b, |tilt| tilt.seen(t_ns, b));
        let v = match self.variometer.matrix_change {
            Some((at, changed)) if t_ns >= at => {
                let m = Matrix3::from_fn(|i, j| changed[i][j]);
                m.try_inverse()
                    .expect("the simulated calibration matrix is invertible")
                    * (seen - o)
            }
            _ => inverse * (seen - o),
        };
        let noise =
            |c: u64| self.variometer.noise_nt * normal(self.seed, STREAM_VARIOMETER + 16 * c, k);
        let f = match self.variometer.f_pier_difference_nt {
            Some(pier) => b.norm() + pier + 0.01 * normal(self.seed, STREAM_F, k),
            None => f64::NAN,
        };
        VariometerSample {
            t_ns,
            uvw: [v[0] + noise(0), v[1] + noise(1), v[2] + noise(2)],
            f,
            temperature_c: temperature[0],
            temperature_electronics_c: temperature[1],
        }
    }

    /// Variometer sample `k`.
    pub fn variometer_sample(&self, k: u64) -> VariometerSample {
        self.reading(&self.inverse_matrix(), k)
    }

    /// All variometer samples, in time order.
    pub fn variometer_samples(&self) -> impl Iterator<Item = VariometerSample> + '_ {
        let inverse = self.inverse_matrix();
        (0..self.sample_count()).map(move |k| self.reading(&inverse, k))
    }

    /// Sample `k` of the reference variometer beside it, correctly installed and already
    /// baseline-corrected (definitive data): the true X, Y, Z plus 0.01 nT noise.
    pub fn reference_sample(&self, k: u64) -> VariometerSample {
        let t_ns = self.sample_time(k);
        let b = self.true_field(t_ns);
        let uvw =
            [0, 1, 2].map(|c| b[c] + 0.01 * normal(self.seed, STREAM_REFERENCE + 16 * c as u64, k));
        VariometerSample {
            t_ns,
            uvw,
            f: f64::NAN,
            temperature_c: f64::NAN,
            temperature_electronics_c: f64::NAN,
        }
    }

    /// The session as the source nodes publish it: batches of `batch` samples and the spots,
    /// merged in data time.
    pub fn records(&self, batch: usize) -> Vec<Record> {
        merged(
            batches(
                self.variometer_samples(),
                batch,
                &self.station,
                &self.sensor,
            ),
            self.spots(),
        )
        .collect()
    }

    /// The absolute spot values, in time order.
    pub fn spots(&self) -> Vec<AbsoluteSpot> {
        let s = &self.spots;
        let mut spots = Vec::new();
        for index in 0.. {
            let jitter =
                (uniform(self.seed, STREAM_SPOT_TIME, index as u64) * s.jitter_ns as f64) as i64;
            let t_ns = self.start_ns + s.first_ns + index as i64 * s.interval_ns + jitter;
            // A set needs the variometer on both sides of its instant.
            if t_ns >= self.start_ns + self.duration_ns - self.sample_interval_ns {
                break;
            }
            let b = self.true_field(t_ns);
            let mut xyz = [0, 1, 2].map(|c| {
                b[c] + s.noise_nt[c]
                    * normal(self.seed, STREAM_SPOT_NOISE + 16 * c as u64, index as u64)
            });
            for (at, error) in &s.blunders {
                if *at == index {
                    for c in 0..3 {
                        xyz[c] += error[c];
                    }
                }
            }
            let mut spot = AbsoluteSpot::new(&self.station, &self.instrument, t_ns, xyz);
            spot.pier = "A".to_string();
            spot.f = (xyz[0] * xyz[0] + xyz[1] * xyz[1] + xyz[2] * xyz[2]).sqrt();
            spot.sigma = s.report_sigma.then_some(s.noise_nt);
            spots.push(spot);
        }
        spots
    }

    /// The spots paired with the variometer interpolated at their instants (only the two
    /// bracketing samples of each spot are generated).
    pub fn spot_pairs(&self) -> Vec<SpotPair> {
        let inverse = self.inverse_matrix();
        self.spots()
            .into_iter()
            .filter_map(|spot| {
                let k = ((spot.t_ns - self.start_ns) / self.sample_interval_ns) as u64;
                let around = [self.reading(&inverse, k), self.reading(&inverse, k + 1)];
                interpolate(&around, spot.t_ns, self.sample_interval_ns)
                    .ok()
                    .map(|variometer| SpotPair {
                        t_ns: spot.t_ns,
                        spot: spot.xyz,
                        variometer,
                        sigma: spot.sigma,
                    })
            })
            .collect()
    }

    /// A matrix and rotation for tests: `Rz(γ)·Ry(β)·Rx(α)` in degrees.
    pub fn rotation(alpha_deg: f64, beta_deg: f64, gamma_deg: f64) -> [[f64; 3]; 3] {
        let q = rz(gamma_deg.to_radians()) * ry(beta_deg.to_radians()) * rx(alpha_deg.to_radians());
        [0, 1, 2].map(|i| [q[(i, 0)], q[(i, 1)], q[(i, 2)]])
    }

    /// The same scenario with another true calibration matrix.
    pub fn with_matrix(mut self, matrix: [[f64; 3]; 3]) -> Scenario {
        self.variometer.matrix = matrix;
        self
    }
}
