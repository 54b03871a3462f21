//! A simulated DI-flux theodolite: readings made from geometry, so that the evaluation
//! ([`crate::di`]) is tested against a field it did not produce.
//!
//! The theodolite stands in the local north-east-down frame. Its horizontal circle reads
//! `A`, the alidade then faces azimuth `α = A + zero`; its vertical circle reads the zenith
//! distance `V` of the line of sight, which is therefore
//! `ℓ = (sin V·cos α, sin V·sin α, −cos V)`: `V` in (0°, 180°) on the sensor-up face, in
//! (180°, 360°) on the transited face, where the same `A` looks the other way. The fluxgate
//! sits on the telescope with its axis a little off the line of sight (collimation, fixed in
//! the telescope: along the trunnion axis and across it), an offset and a scale error; it
//! reads `r = (B·ŝ)/scale + offset`.
//!
//! The observer follows MagPy's sheet: marks up and down, then two pointings in each of the
//! eight positions, 30 s apart, the positions a minute apart, optionally a scale pointing.
//! With the null technique the circle is turned until the fluxgate reads zero (solved by
//! Newton's method on the geometry); with the residual technique it is set a little off the
//! null and the residual is read.

use crate::di::{Mark, Ordinates, Pointing, Position, Reading, ScalarReading};
use geomag_messages::time::{NANOS_PER_MINUTE, NANOS_PER_SECOND};
use nalgebra::Vector3;

/// The instrument.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Theodolite {
    /// Azimuth of the mark (degrees from geographic north).
    pub mark_azimuth_deg: f64,
    /// Azimuth the alidade faces when the horizontal circle reads 0 (degrees).
    pub circle_zero_deg: f64,
    /// The fluxgate axis off the line of sight along the trunnion axis (radians).
    pub collimation_horizontal_rad: f64,
    /// The fluxgate axis off the line of sight across the trunnion axis (radians).
    pub collimation_vertical_rad: f64,
    /// The fluxgate's offset (nT).
    pub offset_nt: f64,
    /// The fluxgate's scale: field per unit of reading (1 for a true sensor).
    pub scale: f64,
}

impl Default for Theodolite {
    /// A well-kept instrument: collimation of about 1′, an offset of 1.5 nT, a true scale.
    fn default() -> Theodolite {
        Theodolite {
            mark_azimuth_deg: 199.1383,
            circle_zero_deg: 188.75,
            collimation_horizontal_rad: 2.5e-4,
            collimation_vertical_rad: -3.5e-4,
            offset_nt: 1.5,
            scale: 1.0,
        }
    }
}

/// How the observer reads the fluxgate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Technique {
    /// The circle turned until the residual is zero.
    Null,
    /// The circle set this far (degrees) off the null, the residual read.
    Residual {
        /// How far off.
        off_deg: f64,
    },
}

/// What the simulated observatory provides to a reading.
pub struct Site<'a> {
    /// The true field (X, Y, Z; nT) at an instant.
    pub field: &'a dyn Fn(i64) -> [f64; 3],
    /// The variometer's ordinates at an instant.
    pub ordinates: &'a dyn Fn(i64) -> Ordinates,
    /// F at the scalar magnetometer (nT) at an instant.
    pub scalar: &'a dyn Fn(i64) -> f64,
    /// F at the DI pier minus F at the scalar magnetometer (nT).
    pub pier_correction_nt: f64,
}

/// Reading noise: what the observer's eye and the fluxgate add.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ReadingNoise {
    /// Of each circle reading (degrees, 1 σ).
    pub angle_deg: f64,
    /// Of each residual (nT, 1 σ).
    pub residual_nt: f64,
}

/// The line of sight for circle readings `a` (horizontal) and `v` (vertical), and the
/// trunnion axis.
fn sight(theodolite: &Theodolite, a_deg: f64, v_deg: f64) -> (Vector3<f64>, Vector3<f64>) {
    let alpha = (a_deg + theodolite.circle_zero_deg).to_radians();
    let v = v_deg.to_radians();
    let line = Vector3::new(v.sin() * alpha.cos(), v.sin() * alpha.sin(), -v.cos());
    let trunnion = Vector3::new(-alpha.sin(), alpha.cos(), 0.0);
    (line, trunnion)
}

/// What the fluxgate reads in the field `b` with the circles at `a`, `v`.
fn fluxgate(theodolite: &Theodolite, b: &Vector3<f64>, a_deg: f64, v_deg: f64) -> f64 {
    let (line, trunnion) = sight(theodolite, a_deg, v_deg);
    let across = line.cross(&trunnion);
    let axis = (line
        + theodolite.collimation_horizontal_rad * trunnion
        + theodolite.collimation_vertical_rad * across)
        .normalize();
    b.dot(&axis) / theodolite.scale + theodolite.offset_nt
}

/// The circle reading near `start` (degrees) where `reading(angle)` is zero.
fn null(reading: impl Fn(f64) -> f64, start: f64) -> f64 {
    let mut angle = start;
    let step = 1e-6;
    for _ in 0..50 {
        let r = reading(angle);
        let slope = (reading(angle + step) - reading(angle - step)) / (2.0 * step);
        let change = r / slope;
        angle -= change;
        if change.abs() < 1e-13 {
            break;
        }
    }
    angle
}

/// Where the observer sets the circle (at the null, or off it with the residual technique)
/// and the residual written down there.
fn observe(
    technique: Technique,
    at_null: f64,
    read: impl Fn(f64) -> f64,
    noise: ReadingNoise,
    normal: &mut dyn FnMut() -> f64,
) -> (f64, f64) {
    let (angle, residual) = match technique {
        Technique::Null => (at_null, 0.0),
        Technique::Residual { off_deg } => (at_null + off_deg, read(at_null + off_deg)),
    };
    (angle, residual + noise.residual_nt * normal())
}

/// One simulated reading starting at `start_ns`. `noise` draws one standard normal number per
/// call (the caller's generator).
pub fn reading(
    theodolite: &Theodolite,
    technique: Technique,
    site: &Site,
    start_ns: i64,
    with_scale: bool,
    noise: ReadingNoise,
    normal: &mut dyn FnMut() -> f64,
) -> Reading {
    let t = theodolite;
    let mut marks = Vec::new();
    let up = t.mark_azimuth_deg - t.circle_zero_deg;
    let angle_noise = |normal: &mut dyn FnMut() -> f64| noise.angle_deg * normal();
    marks.push((Mark::FirstUp, (up + angle_noise(normal)).rem_euclid(360.0)));
    marks.push((
        Mark::FirstDown,
        (up + 180.0 + angle_noise(normal)).rem_euclid(360.0),
    ));
    let mut pointings = Vec::new();
    let mut clock = start_ns + 60 * NANOS_PER_SECOND;
    let declination_of = |b: [f64; 3]| b[1].atan2(b[0]).to_degrees();
    let inclination_of = |b: [f64; 3]| b[2].atan2(b[0].hypot(b[1])).to_degrees();
    // MagPy's sheet: the line of sight's azimuth from the meridian and the face.
    let plan = [
        (Position::EastUp, 90.0, 90.0),
        (Position::WestDown, 270.0, 90.0),
        (Position::EastDown, 90.0, 270.0),
        (Position::WestUp, 270.0, 270.0),
    ];
    for (position, from_meridian, v_deg) in plan {
        for _ in 0..2 {
            let b = (site.field)(clock);
            let field = Vector3::from(b);
            // The transited face looks half a turn from where its circle reads.
            let flip = if v_deg > 180.0 { 180.0 } else { 0.0 };
            let nominal = declination_of(b) + from_meridian - flip - t.circle_zero_deg;
            let read = |a| fluxgate(t, &field, a, v_deg);
            let (a, residual_nt) = observe(technique, null(read, nominal), read, noise, normal);
            pointings.push(Pointing {
                position,
                t_ns: clock,
                angle_deg: (a + angle_noise(normal)).rem_euclid(360.0),
                residual_nt,
                ordinates: Some((site.ordinates)(clock)),
            });
            clock += 30 * NANOS_PER_SECOND;
        }
        clock += 30 * NANOS_PER_SECOND;
    }
    // Inclination: the alidade in the magnetic meridian, facing north or south.
    let plan = [
        (Position::NorthUp, 0.0),
        (Position::SouthDown, 0.0),
        (Position::NorthDown, 180.0),
        (Position::SouthUp, 180.0),
    ];
    let mut scalar = Vec::new();
    let mut last = None;
    for (position, facing) in plan {
        for _ in 0..2 {
            let b = (site.field)(clock);
            let field = Vector3::from(b);
            let a = (declination_of(b) + facing - t.circle_zero_deg).rem_euclid(360.0);
            let i = inclination_of(b);
            let nominal = match position {
                Position::NorthUp => i,
                Position::SouthDown => 180.0 + i,
                Position::NorthDown => 360.0 - i,
                _ => 180.0 - i,
            };
            let read = |v| fluxgate(t, &field, a, v);
            let (v, residual_nt) = observe(technique, null(read, nominal), read, noise, normal);
            let ordinates = (site.ordinates)(clock);
            pointings.push(Pointing {
                position,
                t_ns: clock,
                angle_deg: (v + angle_noise(normal)).rem_euclid(360.0),
                residual_nt,
                ordinates: Some(ordinates),
            });
            scalar.push(ScalarReading {
                t_ns: clock,
                f_nt: (site.scalar)(clock),
                ordinates,
            });
            last = Some((a, v, field));
            clock += 30 * NANOS_PER_SECOND;
        }
        clock += 30 * NANOS_PER_SECOND;
    }
    let scale = with_scale.then(|| {
        let (a, v, _) = last.expect("inclination pointings");
        let partner = *pointings.last().expect("pointings");
        let turned = v + 0.2;
        let field = Vector3::from((site.field)(clock));
        [
            partner,
            Pointing {
                position: partner.position,
                t_ns: clock,
                angle_deg: turned,
                residual_nt: fluxgate(t, &field, a, turned) + noise.residual_nt * normal(),
                ordinates: Some((site.ordinates)(clock)),
            },
        ]
    });
    marks.push((Mark::SecondUp, (up + angle_noise(normal)).rem_euclid(360.0)));
    marks.push((
        Mark::SecondDown,
        (up + 180.0 + angle_noise(normal)).rem_euclid(360.0),
    ));
    Reading {
        marks,
        pointings,
        scale,
        azimuth_deg: t.mark_azimuth_deg,
        pier_correction_nt: site.pier_correction_nt,
        scalar,
        collimation: true,
        hemisphere: None,
    }
}

/// The readings of a simulated session: one every spot interval, from the scenario's first
/// set on. They are reduced, as an observatory reduces them, with its main HEZ variometer: a
/// well-installed one, oriented in the mean magnetic meridian, its baselines near the mean
/// field (the misoriented sensor under calibration would carry its errors into the spots, in
/// proportion to the field's change during the reading). F comes from a scalar magnetometer
/// with 0.05 nT of noise, the DI pier 0.8 nT below it. `noise` is the observer's.
pub fn scenario_readings(
    scenario: &crate::simulate::Scenario,
    theodolite: &Theodolite,
    technique: Technique,
    noise: ReadingNoise,
) -> Vec<Reading> {
    use crate::simulate::normal;
    const STREAM_READING: u64 = 7;
    const STREAM_SCALAR: u64 = 8;
    const PIER_NT: f64 = 0.8;
    let field = |t: i64| scenario.true_field(t);
    let [x0, y0, z0] = scenario.field.main_nt;
    let (sin_d, cos_d) = y0.atan2(x0).sin_cos();
    let h0 = x0.hypot(y0);
    let ordinates = |t: i64| {
        let [x, y, z] = scenario.true_field(t);
        Ordinates {
            h: x * cos_d + y * sin_d - h0,
            e: -x * sin_d + y * cos_d,
            z: z - z0,
        }
    };
    let scalar = |t: i64| {
        let [x, y, z] = scenario.true_field(t);
        let k = ((t - scenario.start_ns) / NANOS_PER_SECOND) as u64;
        (x * x + y * y + z * z).sqrt() - PIER_NT + 0.05 * normal(scenario.seed, STREAM_SCALAR, k)
    };
    let site = Site {
        field: &field,
        ordinates: &ordinates,
        scalar: &scalar,
        pier_correction_nt: PIER_NT,
    };
    // Marks, 16 pointings and the scale pointing take under 15 minutes.
    let length_ns = 15 * NANOS_PER_MINUTE;
    let end_ns = scenario.start_ns + scenario.duration_ns - scenario.sample_interval_ns;
    let mut draw = 0u64;
    (0..)
        .map(|k| scenario.start_ns + scenario.spots.first_ns + k * scenario.spots.interval_ns)
        .take_while(|start| start + length_ns < end_ns)
        .map(|start| {
            reading(
                theodolite,
                technique,
                &site,
                start,
                true,
                noise,
                &mut || {
                    draw += 1;
                    normal(scenario.seed, STREAM_READING, draw)
                },
            )
        })
        .collect()
}
