//! DI-flux readings evaluated by the residual method: marks and telescope pointings with
//! their fluxgate residuals, reduced with the variometer and a scalar magnetometer, give the
//! absolute D, I, F, H, Z, the baselines, the fluxgate's scale value and, for readings written
//! on MagPy's sheet, its collimation terms.
//!
//! The conventions are those of USGS geomag-algorithms (`residual`) and MagPy
//! (`absolutes`), which agree on every formula used here (docs/guide.md, "DI-flux readings"):
//! - each pointing is corrected by its residual and the variometer at its own instant, then
//!   the pointings of one position are averaged;
//! - the inclination is iterated with F reduced to each I pointing,
//!   `f_t = F̄ + (h_t − h̄)·cos I + (z_t − z̄)·sin I + (e_t² − ē²)/(2·F̄)`, where F̄, h̄, ē, z̄
//!   are the means over the scalar readings; the declination is iterated with the H baseline;
//! - the ordinates h, e, z are taken in the frame they are given in (an HEZ variometer: h
//!   along the sensor's first axis, e its second), so that `H = √((h + H_b)² + e²)` and
//!   `D = D_b + atan(e / (h + H_b))`;
//! - D is a direction over the full circle, in (−180°, 180°]: each declination pointing is
//!   turned to magnetic north by its position (the line of sight east or west of the meridian,
//!   the face telling whether the circle reads it directly or half a turn away, as the marks
//!   read with the sensor up are half a turn from those with it down), so that a polar
//!   station's D of 120° or −150° is not folded.
//! - the hemisphere (the sign of I) signs the inclination residuals; a reading may state it
//!   (USGS's `hemisphere`), and a statement the evaluated I contradicts is reported.
//!
//! Nothing here reads a file or a clock: [`evaluate`] is a function of the [`Reading`].

use std::fmt;

/// A telescope position of a DI-flux reading.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Position {
    /// Declination: telescope horizontal, west, sensor down.
    WestDown,
    /// Declination: east, sensor down.
    EastDown,
    /// Declination: west, sensor up.
    WestUp,
    /// Declination: east, sensor up.
    EastUp,
    /// Inclination: in the magnetic meridian, south, sensor down.
    SouthDown,
    /// Inclination: north, sensor up.
    NorthUp,
    /// Inclination: south, sensor up.
    SouthUp,
    /// Inclination: north, sensor down.
    NorthDown,
}

impl Position {
    /// The four declination positions.
    pub const DECLINATION: [Position; 4] = [
        Position::WestDown,
        Position::EastDown,
        Position::WestUp,
        Position::EastUp,
    ];
    /// The four inclination positions.
    pub const INCLINATION: [Position; 4] = [
        Position::SouthDown,
        Position::NorthUp,
        Position::SouthUp,
        Position::NorthDown,
    ];

    /// The name used in USGS reading files.
    pub fn name(self) -> &'static str {
        match self {
            Position::WestDown => "WestDown",
            Position::EastDown => "EastDown",
            Position::WestUp => "WestUp",
            Position::EastUp => "EastUp",
            Position::SouthDown => "SouthDown",
            Position::NorthUp => "NorthUp",
            Position::SouthUp => "SouthUp",
            Position::NorthDown => "NorthDown",
        }
    }

    /// Whether the position measures declination (else inclination).
    pub fn is_declination(self) -> bool {
        Position::DECLINATION.contains(&self)
    }

    /// The sign with which the residual's angle enters (the "meridian" sign of USGS).
    fn meridian_sign(self) -> f64 {
        match self {
            Position::EastUp | Position::EastDown | Position::SouthDown | Position::NorthUp => 1.0,
            Position::WestUp | Position::WestDown | Position::SouthUp | Position::NorthDown => -1.0,
        }
    }

    /// The residual's direction along the vertical circle (inclination positions).
    fn direction_sign(self) -> f64 {
        match self {
            Position::SouthDown | Position::NorthDown => 1.0,
            _ => -1.0,
        }
    }

    /// What turns a declination pointing's horizontal circle reading into magnetic north as
    /// the sensor-down marks read it (degrees): the line of sight is a quarter turn west
    /// (`West…`) or east (`East…`) of the meridian, and a pointing on the face of the
    /// sensor-up marks reads half a turn from the other face. USGS files name the face by
    /// `Up`/`Down` (`EastUp` and `WestUp` share it); on MagPy's sheet (`magpy_sheet`)
    /// `EastUp` and `WestDown` are taken on the face of the sensor-up marks, `EastDown` and
    /// `WestUp` on the other (the NXY readings give MagPy's D so, and no other pairing
    /// does). 0 for an inclination position.
    fn to_north_deg(self, magpy_sheet: bool) -> f64 {
        let (east, up_face) = match (self, magpy_sheet) {
            (Position::EastUp, _) => (true, true),
            (Position::EastDown, _) => (true, false),
            (Position::WestUp, false) | (Position::WestDown, true) => (false, true),
            (Position::WestDown, false) | (Position::WestUp, true) => (false, false),
            _ => return 0.0,
        };
        let sight_to_north = if east { -90.0 } else { 90.0 };
        let face = if up_face { -180.0 } else { 0.0 };
        sight_to_north + face
    }

    /// The position whose first pointing is the spot's instant: USGS's `WestDown`, the same
    /// pointing MagPy's sheet calls `WestUp` (see [`Position::to_north_deg`]), so that a
    /// reading gives the same spot under either name.
    pub fn of_spot(magpy_sheet: bool) -> Position {
        if magpy_sheet {
            Position::WestUp
        } else {
            Position::WestDown
        }
    }

    /// What brings the vertical circle reading to the inclination (degrees).
    fn shift_deg(self) -> f64 {
        match self {
            Position::SouthDown => -180.0,
            Position::SouthUp => 180.0,
            Position::NorthDown => 360.0,
            _ => 0.0,
        }
    }
}

impl fmt::Display for Position {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A pointing of the telescope at the azimuth mark.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Mark {
    /// First mark reading, sensor up.
    FirstUp,
    /// First mark reading, sensor down.
    FirstDown,
    /// Second mark reading, sensor up.
    SecondUp,
    /// Second mark reading, sensor down.
    SecondDown,
}

impl Mark {
    /// Whether the sensor was up.
    pub fn is_up(self) -> bool {
        matches!(self, Mark::FirstUp | Mark::SecondUp)
    }
}

/// Variometer ordinates (nT) at an instant, in the frame the reading is reduced in.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ordinates {
    /// Along the first horizontal axis.
    pub h: f64,
    /// Along the second horizontal axis.
    pub e: f64,
    /// Vertical.
    pub z: f64,
}

impl Ordinates {
    /// The ordinates as `[h, e, z]`.
    pub fn to_array(self) -> [f64; 3] {
        [self.h, self.e, self.z]
    }
}

/// One pointing in a declination or inclination position.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pointing {
    /// The position.
    pub position: Position,
    /// Its instant (ns since the Unix epoch, UTC).
    pub t_ns: i64,
    /// The circle reading (degrees): horizontal for declination, vertical for inclination.
    pub angle_deg: f64,
    /// The fluxgate residual (nT; 0 with the null method).
    pub residual_nt: f64,
    /// The variometer at the pointing's instant; a reading cannot be evaluated without it.
    pub ordinates: Option<Ordinates>,
}

/// A scalar reading with the variometer at its instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScalarReading {
    /// Its instant.
    pub t_ns: i64,
    /// F (nT) where the scalar magnetometer is, before the pier correction.
    pub f_nt: f64,
    /// The variometer at that instant.
    pub ordinates: Ordinates,
}

/// A DI-flux reading: what the observer wrote down, with the variometer and scalar values.
#[derive(Debug, Clone, PartialEq)]
pub struct Reading {
    /// The mark readings (horizontal circle, degrees).
    pub marks: Vec<(Mark, f64)>,
    /// The pointings, in the order taken.
    pub pointings: Vec<Pointing>,
    /// A scale-value pair: a pointing and one turned a fraction of a degree from it along
    /// the vertical circle (USGS's NorthDownScale, MagPy's 17th position).
    pub scale: Option<[Pointing; 2]>,
    /// The azimuth of the mark (degrees from geographic north).
    pub azimuth_deg: f64,
    /// Added to the scalar readings to give F at the DI pier (nT).
    pub pier_correction_nt: f64,
    /// The scalar readings F is reduced from.
    pub scalar: Vec<ScalarReading>,
    /// Whether the positions follow the sensor-up/sensor-down sheet the collimation terms
    /// are defined on (MagPy's); USGS files name theirs by telescope face.
    pub collimation: bool,
    /// The hemisphere the reading states (+1 north, −1 south; USGS's `hemisphere`), when it
    /// states one: it signs the inclination residuals, and an I of the other sign is reported
    /// ([`Evaluation::hemisphere_disagreement`]).
    pub hemisphere: Option<f64>,
}

/// Why a reading cannot be evaluated. Each names the field at fault.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum DiError {
    /// A position has no pointing.
    #[error("no {0} pointing")]
    MissingPosition(Position),
    /// No mark reading with the sensor up, or none with it down.
    #[error("no mark reading with the sensor {0}")]
    MissingMark(&'static str),
    /// A pointing has no variometer ordinates.
    #[error("{position} pointing at {t}: no variometer ordinates", t = geomag_messages::time::Iso(*t_ns))]
    MissingOrdinates {
        /// Its position.
        position: Position,
        /// Its instant.
        t_ns: i64,
    },
    /// Nothing to take F from.
    #[error("no scalar reading (F)")]
    NoScalar,
    /// A residual at least as large as the field it is a component of.
    #[error(
        "{position} residual {residual_nt} nT is not smaller than the field ({field_nt:.1} nT)"
    )]
    ResidualTooLarge {
        /// Its position.
        position: Position,
        /// The residual (nT).
        residual_nt: f64,
        /// The field it was compared with (nT).
        field_nt: f64,
    },
    /// A value that is not a finite number.
    #[error("{0} is not a finite number")]
    NotFinite(&'static str),
    /// Two declination positions see magnetic north half a turn apart: a position written
    /// under the wrong name (east for west, or the face).
    #[error("the {position} pointings put magnetic north {apart_deg:.1}° from the {first} pointings' (a position named wrongly?)")]
    HalfTurn {
        /// The position that disagrees.
        position: Position,
        /// The first declination position.
        first: Position,
        /// How far apart (degrees).
        apart_deg: f64,
    },
    /// The inclination iteration did not settle.
    #[error("the inclination did not converge (last change {change_deg:e}°)")]
    NotConverged {
        /// The last change (degrees).
        change_deg: f64,
    },
}

/// An absolute value over the pointings it was measured in.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Absolute {
    /// The absolute value (degrees for D, nT for H and Z).
    pub absolute: f64,
    /// The baseline: absolute minus the variometer's contribution.
    pub baseline: f64,
    /// The first pointing's instant.
    pub start_ns: i64,
    /// The last pointing's instant.
    pub end_ns: i64,
}

/// The collimation terms of the 4 + 4 positions, in MagPy's units: each is an angle (rad)
/// multiplied by the field it displaces (nT).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Collimation {
    /// Declination: the sensor's offset (S0).
    pub dec_s0: f64,
    /// Declination: the sensor's misalignment in the horizontal plane (δH).
    pub dec_delta_h: f64,
    /// Declination: the sensor's misalignment in the vertical plane (εZ).
    pub dec_epsilon_z: f64,
    /// Inclination: the sensor's offset (S0).
    pub inc_s0: f64,
    /// Inclination: the sensor's misalignment (εZ).
    pub inc_epsilon_z: f64,
}

/// The baselines of a reading: what the variometer ordinates are added to.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Baselines {
    /// H baseline (nT): `H = √((h + H_b)² + e²)`.
    pub h_nt: f64,
    /// D baseline (degrees): `D = D_b + atan(e / (h + H_b))`.
    pub d_deg: f64,
    /// Z baseline (nT): `Z = Z_b + z`.
    pub z_nt: f64,
}

/// The absolute field at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Field {
    /// Declination (degrees).
    pub d_deg: f64,
    /// Inclination (degrees).
    pub i_deg: f64,
    /// Horizontal intensity (nT).
    pub h_nt: f64,
    /// North (nT).
    pub x_nt: f64,
    /// East (nT).
    pub y_nt: f64,
    /// Vertical, down (nT).
    pub z_nt: f64,
    /// Total intensity (nT): the vector's magnitude.
    pub f_nt: f64,
}

impl Baselines {
    /// The absolute field the baselines give with these ordinates.
    pub fn restate(&self, at: Ordinates) -> Field {
        let h = (self.h_nt + at.h).hypot(at.e);
        let d_deg = self.d_deg + (at.e / (at.h + self.h_nt)).atan().to_degrees();
        let z = self.z_nt + at.z;
        Field {
            d_deg,
            i_deg: z.atan2(h).to_degrees(),
            h_nt: h,
            x_nt: h * d_deg.to_radians().cos(),
            y_nt: h * d_deg.to_radians().sin(),
            z_nt: z,
            f_nt: h.hypot(z),
        }
    }
}

/// A reading's results.
#[derive(Debug, Clone, PartialEq)]
pub struct Evaluation {
    /// D (degrees) over the declination pointings.
    pub declination: Absolute,
    /// H (nT) over the inclination pointings.
    pub horizontal: Absolute,
    /// Z (nT) over the inclination pointings.
    pub vertical: Absolute,
    /// I (degrees) over the inclination pointings.
    pub inclination_deg: f64,
    /// F (nT) at the pier over the inclination pointings, pier correction applied.
    pub f_nt: f64,
    /// +1 north of the magnetic equator, −1 south: the reading's statement when it makes
    /// one, else the sign of I.
    pub hemisphere: f64,
    /// The reading states a hemisphere the evaluated I contradicts: a sentence saying so.
    pub hemisphere_disagreement: Option<String>,
    /// The baselines.
    pub baselines: Baselines,
    /// The fluxgate's scale value (field change per residual change, 1 for a true sensor),
    /// when the reading has a scale pair with different residuals.
    pub scale_value: Option<f64>,
    /// The collimation terms, for readings on MagPy's sheet.
    pub collimation: Option<Collimation>,
    /// The spot's instant: the first pointing of [`Position::of_spot`] (USGS's `WestDown`).
    pub spot_ns: i64,
    /// The variometer ordinates there.
    pub spot_ordinates: Ordinates,
    /// The field restated there.
    pub spot: Field,
}

/// How closely the iteration settles (degrees of I, nT of H baseline).
const SETTLED_DEG: f64 = 1e-10;
const SETTLED_NT: f64 = 1e-8;
const MAX_ITERATIONS: usize = 100;

/// `x` in (−180, 180].
fn wrap180(x: f64) -> f64 {
    let r = x.rem_euclid(360.0);
    if r > 180.0 {
        r - 360.0
    } else {
        r
    }
}

/// `x` in (−90, 90]: an axis, defined up to 180°.
fn wrap90(x: f64) -> f64 {
    let r = x.rem_euclid(180.0);
    if r > 90.0 {
        r - 180.0
    } else {
        r
    }
}

/// The mean of angles near one another (degrees), `period` 360 for directions, 180 for axes.
fn mean_angle(angles: impl IntoIterator<Item = f64>, period: f64) -> f64 {
    let wrap = if period == 180.0 { wrap90 } else { wrap180 };
    let mut iter = angles.into_iter();
    let Some(first) = iter.next() else {
        return f64::NAN;
    };
    let (mut sum, mut n) = (0.0, 1.0);
    for a in iter {
        sum += wrap(a - first);
        n += 1.0;
    }
    first + sum / n
}

fn mean(values: impl IntoIterator<Item = f64>) -> f64 {
    let (sum, n) = values
        .into_iter()
        .fold((0.0, 0usize), |(s, n), v| (s + v, n + 1));
    sum / n as f64
}

/// One position's pointings with their ordinates.
struct Group<'a> {
    position: Position,
    pointings: Vec<(&'a Pointing, Ordinates)>,
}

impl Group<'_> {
    fn mean_ordinates(&self) -> Ordinates {
        mean_ordinates(self.pointings.iter().map(|(_, o)| *o))
    }
}

fn mean_ordinates(ordinates: impl Iterator<Item = Ordinates> + Clone) -> Ordinates {
    Ordinates {
        h: mean(ordinates.clone().map(|o| o.h)),
        e: mean(ordinates.clone().map(|o| o.e)),
        z: mean(ordinates.map(|o| o.z)),
    }
}

fn groups<'a>(reading: &'a Reading, positions: [Position; 4]) -> Result<Vec<Group<'a>>, DiError> {
    positions
        .iter()
        .map(|&position| {
            let pointings = reading
                .pointings
                .iter()
                .filter(|p| p.position == position)
                .map(|p| {
                    p.ordinates
                        .map(|o| (p, o))
                        .ok_or(DiError::MissingOrdinates {
                            position,
                            t_ns: p.t_ns,
                        })
                })
                .collect::<Result<Vec<_>, _>>()?;
            if pointings.is_empty() {
                return Err(DiError::MissingPosition(position));
            }
            Ok(Group {
                position,
                pointings,
            })
        })
        .collect()
}

/// F reduced to an instant from the scalar readings' mean (see the module's formula).
struct ScalarMean {
    f: f64,
    at: Ordinates,
}

impl ScalarMean {
    fn reduced(&self, to: Ordinates, inclination_deg: f64) -> f64 {
        let (sin_i, cos_i) = inclination_deg.to_radians().sin_cos();
        self.f
            + (to.h - self.at.h) * cos_i
            + (to.z - self.at.z) * sin_i
            + (to.e * to.e - self.at.e * self.at.e) / (2.0 * self.f)
    }
}

/// The angle (degrees) a residual stands for in a field of `field_nt`.
fn residual_angle(p: &Pointing, field_nt: f64) -> Result<f64, DiError> {
    if p.residual_nt.abs() >= field_nt.abs() {
        return Err(DiError::ResidualTooLarge {
            position: p.position,
            residual_nt: p.residual_nt,
            field_nt,
        });
    }
    Ok((p.residual_nt / field_nt).asin().to_degrees())
}

/// The declination pointings, each brought to the east-west axis it was aligned with
/// (degrees), by position.
fn east_west_axes(groups: &[Group], h_baseline: f64) -> Result<Vec<f64>, DiError> {
    groups
        .iter()
        .map(|g| {
            let per_pointing = g
                .pointings
                .iter()
                .map(|(p, o)| {
                    let across = o.h + h_baseline;
                    let field = across.hypot(o.e);
                    let residual = residual_angle(p, field)?;
                    Ok(p.angle_deg + g.position.meridian_sign() * residual
                        - o.e.atan2(across).to_degrees())
                })
                .collect::<Result<Vec<f64>, DiError>>()?;
            Ok(mean_angle(per_pointing, 360.0))
        })
        .collect()
}

/// Each inclination position's estimate of I (degrees).
fn inclination_estimates(
    groups: &[Group],
    scalar: &ScalarMean,
    inclination_deg: f64,
    stated: Option<f64>,
) -> Result<(Vec<f64>, Vec<f64>), DiError> {
    let hemisphere = stated.unwrap_or_else(|| hemisphere_of(inclination_deg));
    let mut estimates = Vec::with_capacity(groups.len());
    let mut fields = Vec::with_capacity(groups.len());
    for g in groups {
        let mut per_pointing = Vec::with_capacity(g.pointings.len());
        for (p, o) in &g.pointings {
            let f = scalar.reduced(*o, inclination_deg);
            let residual = residual_angle(p, f)?;
            let position = g.position;
            let estimate = position.shift_deg()
                + position.meridian_sign()
                    * (p.angle_deg + position.direction_sign() * hemisphere * residual);
            per_pointing.push(wrap180(estimate));
            fields.push(f);
        }
        estimates.push(mean_angle(per_pointing, 360.0));
    }
    Ok((estimates, fields))
}

/// +1 north of the magnetic equator (I ≥ 0), −1 south.
fn hemisphere_of(i_deg: f64) -> f64 {
    if i_deg < 0.0 {
        -1.0
    } else {
        1.0
    }
}

/// I from the positions' estimates, in [−90°, 90°].
fn inclination_of(estimates: &[f64]) -> f64 {
    let i = wrap180(mean_angle(estimates.iter().copied(), 360.0));
    if i > 90.0 {
        i - 180.0
    } else if i < -90.0 {
        i + 180.0
    } else {
        i
    }
}

fn check_finite(reading: &Reading) -> Result<(), DiError> {
    let finite = |x: f64, what| {
        if x.is_finite() {
            Ok(())
        } else {
            Err(DiError::NotFinite(what))
        }
    };
    finite(reading.azimuth_deg, "the mark azimuth")?;
    finite(reading.pier_correction_nt, "the pier correction")?;
    for (_, angle) in &reading.marks {
        finite(*angle, "a mark reading")?;
    }
    for p in reading
        .pointings
        .iter()
        .chain(reading.scale.iter().flatten())
    {
        finite(p.angle_deg, "a circle reading")?;
        finite(p.residual_nt, "a residual")?;
        if let Some(o) = p.ordinates {
            for v in o.to_array() {
                finite(v, "a variometer ordinate")?;
            }
        }
    }
    for s in &reading.scalar {
        finite(s.f_nt, "a scalar reading")?;
        for v in s.ordinates.to_array() {
            finite(v, "a variometer ordinate")?;
        }
    }
    Ok(())
}

/// Evaluates a reading (see the module's conventions).
///
/// # Errors
/// [`DiError`] naming what is missing or impossible.
pub fn evaluate(reading: &Reading) -> Result<Evaluation, DiError> {
    check_finite(reading)?;
    let stated = reading.hemisphere.map(f64::signum);
    let declination = groups(reading, Position::DECLINATION)?;
    let inclination = groups(reading, Position::INCLINATION)?;
    let down: Vec<f64> = reading
        .marks
        .iter()
        .filter(|(m, _)| !m.is_up())
        .map(|(_, a)| *a)
        .collect();
    let up: Vec<f64> = reading
        .marks
        .iter()
        .filter(|(m, _)| m.is_up())
        .map(|(_, a)| *a)
        .collect();
    if up.is_empty() {
        return Err(DiError::MissingMark("up"));
    }
    if down.is_empty() {
        return Err(DiError::MissingMark("down"));
    }
    // The mark as the sensor-down face reads it: the sensor-up readings are half a turn away.
    let mark_deg = mean_angle(
        down.iter().copied().chain(up.iter().map(|a| a - 180.0)),
        180.0,
    );
    if reading.scalar.is_empty() {
        return Err(DiError::NoScalar);
    }
    let scalar = ScalarMean {
        f: mean(reading.scalar.iter().map(|s| s.f_nt)) + reading.pier_correction_nt,
        at: mean_ordinates(reading.scalar.iter().map(|s| s.ordinates)),
    };
    let i_ordinates = mean_ordinates(
        inclination
            .iter()
            .flat_map(|g| g.pointings.iter().map(|(_, o)| *o)),
    );

    // Start from the circle readings alone, then let I, F and the H baseline settle.
    let raw: Vec<f64> = inclination
        .iter()
        .map(|g| {
            let p = g.position;
            wrap180(
                p.shift_deg()
                    + p.meridian_sign()
                        * mean_angle(g.pointings.iter().map(|(q, _)| q.angle_deg), 360.0),
            )
        })
        .collect();
    let mut i_deg = inclination_of(&raw);
    let mut h_baseline = f64::NAN;
    let mut f_nt = f64::NAN;
    let mut change_deg = f64::INFINITY;
    let mut settled = false;
    // Each inclination position's estimate of I at the last iteration (the collimation's).
    let mut estimates = Vec::new();
    for _ in 0..MAX_ITERATIONS {
        let (next_estimates, fields) = inclination_estimates(&inclination, &scalar, i_deg, stated)?;
        estimates = next_estimates;
        let next_i = inclination_of(&estimates);
        f_nt = mean(fields);
        let h = f_nt * next_i.to_radians().cos();
        let next_h_baseline = (h * h - i_ordinates.e * i_ordinates.e).sqrt() - i_ordinates.h;
        change_deg = (next_i - i_deg).abs();
        let h_change = (next_h_baseline - h_baseline).abs();
        i_deg = next_i;
        h_baseline = next_h_baseline;
        if change_deg < SETTLED_DEG && h_change < SETTLED_NT {
            settled = true;
            break;
        }
    }
    if !settled || !h_baseline.is_finite() {
        return Err(DiError::NotConverged { change_deg });
    }
    let (sin_i, cos_i) = i_deg.to_radians().sin_cos();
    let h_nt = f_nt * cos_i;
    let z_nt = f_nt * sin_i;
    let z_baseline = z_nt - i_ordinates.z;

    let axes = east_west_axes(&declination, h_baseline)?;
    // Magnetic north as each position sees it, in the sensor-down face's circle: a quarter
    // turn from the line of sight, half a turn more for a sensor-up reading.
    let norths: Vec<f64> = declination
        .iter()
        .zip(&axes)
        .map(|(g, axis)| axis + g.position.to_north_deg(reading.collimation))
        .collect();
    for (g, north) in declination.iter().zip(&norths) {
        let apart = wrap180(north - norths[0]).abs();
        if apart > 90.0 {
            return Err(DiError::HalfTurn {
                position: g.position,
                first: declination[0].position,
                apart_deg: apart,
            });
        }
    }
    // Averaged in the order the positions were taken, whatever their names: a reading
    // written from MagPy's sheet to USGS's names gives the same D to the last bit.
    let mut in_time: Vec<(i64, f64)> = declination
        .iter()
        .zip(&norths)
        .map(|(g, north)| {
            let first = g.pointings.iter().map(|(p, _)| p.t_ns).min();
            (first.unwrap_or(i64::MAX), *north)
        })
        .collect();
    in_time.sort_by_key(|(t, _)| *t);
    let north_deg = mean_angle(in_time.iter().map(|(_, n)| *n), 360.0);
    let d_baseline = wrap180(north_deg - mark_deg + reading.azimuth_deg);
    let baselines = Baselines {
        h_nt: h_baseline,
        d_deg: d_baseline,
        z_nt: z_baseline,
    };
    let d_ordinates = mean_ordinates(
        declination
            .iter()
            .flat_map(|g| g.pointings.iter().map(|(_, o)| *o)),
    );
    let d_deg = d_baseline
        + (d_ordinates.e / (d_ordinates.h + h_baseline))
            .atan()
            .to_degrees();

    let span = |groups: &[Group]| {
        let times = groups
            .iter()
            .flat_map(|g| g.pointings.iter().map(|(p, _)| p.t_ns));
        (
            times.clone().min().expect("non-empty"),
            times.max().expect("non-empty"),
        )
    };
    let (d_start, d_end) = span(&declination);
    let (i_start, i_end) = span(&inclination);
    let spot_position = Position::of_spot(reading.collimation);
    let (spot_pointing, spot_ordinates) = declination
        .iter()
        .find(|g| g.position == spot_position)
        .expect("every declination position")
        .pointings
        .iter()
        .min_by_key(|(p, _)| p.t_ns)
        .map(|(p, o)| (**p, *o))
        .expect("non-empty");
    let hemisphere = stated.unwrap_or_else(|| hemisphere_of(i_deg));
    let hemisphere_disagreement = stated.filter(|s| *s != hemisphere_of(i_deg)).map(|s| {
        format!(
            "the reading states the {} hemisphere (hemisphere {s:+}) but I is {i_deg:.4}°",
            if s < 0.0 { "southern" } else { "northern" }
        )
    });
    let spot = baselines.restate(spot_ordinates);
    // MagPy scales the declination terms by H at the reading's first pointing.
    let first_ordinates = declination
        .iter()
        .flat_map(|g| g.pointings.iter())
        .min_by_key(|(p, _)| p.t_ns)
        .map(|(_, o)| *o)
        .expect("non-empty");
    let collimation = reading.collimation.then(|| {
        collimation(
            &axes,
            &declination,
            &inclination,
            &estimates,
            i_deg,
            f_nt,
            baselines.restate(first_ordinates).h_nt,
        )
    });
    Ok(Evaluation {
        declination: Absolute {
            absolute: d_deg,
            baseline: d_baseline,
            start_ns: d_start,
            end_ns: d_end,
        },
        horizontal: Absolute {
            absolute: h_nt,
            baseline: h_baseline,
            start_ns: i_start,
            end_ns: i_end,
        },
        vertical: Absolute {
            absolute: z_nt,
            baseline: z_baseline,
            start_ns: i_start,
            end_ns: i_end,
        },
        inclination_deg: i_deg,
        f_nt,
        hemisphere,
        hemisphere_disagreement,
        baselines,
        scale_value: scale_value(reading, i_deg, f_nt),
        collimation,
        spot_ns: spot_pointing.t_ns,
        spot_ordinates,
        spot,
    })
}

/// The scale value from the scale pair: the field's angular change between the two pointings
/// (the circle turned, plus the variation) against the residual's change.
fn scale_value(reading: &Reading, i_deg: f64, f_nt: f64) -> Option<f64> {
    let [first, second] = reading.scale?;
    let (a, b) = (first.ordinates?, second.ordinates?);
    let (sin_i, cos_i) = i_deg.to_radians().sin_cos();
    let variation = (-sin_i * (b.h - a.h) + cos_i * (b.z - a.z)) / f_nt;
    let turned = (second.angle_deg - first.angle_deg).to_radians();
    let residual_change = (second.residual_nt - first.residual_nt).abs();
    (residual_change > 0.0).then(|| f_nt * (turned + variation).abs() / residual_change)
}

/// MagPy's collimation terms from the 4 + 4 positions: sums of the positions' angles whose
/// whole turns cancel, scaled by the field they displace.
fn collimation(
    axes: &[f64],
    declination: &[Group],
    inclination: &[Group],
    estimates: &[f64],
    i_deg: f64,
    f_nt: f64,
    h_nt: f64,
) -> Collimation {
    let d = |p: Position| {
        let k = declination
            .iter()
            .position(|g| g.position == p)
            .expect("all four positions");
        axes[k]
    };
    let combine = |terms: [f64; 4]| wrap180(terms.iter().sum::<f64>()).to_radians() / 4.0 * h_nt;
    let (eu, wd, ed, wu) = (
        d(Position::EastUp),
        d(Position::WestDown),
        d(Position::EastDown),
        d(Position::WestUp),
    );
    let of = |p: Position| {
        inclination
            .iter()
            .position(|g| g.position == p)
            .expect("all four positions")
    };
    let (nu, sd, nd, su) = (
        of(Position::NorthUp),
        of(Position::SouthDown),
        of(Position::NorthDown),
        of(Position::SouthUp),
    );
    let ordinates: Vec<Ordinates> = inclination.iter().map(Group::mean_ordinates).collect();
    let offset_sum = |v: &dyn Fn(usize) -> f64| v(nu) - v(sd) + v(nd) - v(su);
    let tilt_sum = |v: &dyn Fn(usize) -> f64| v(nu) + v(sd) - v(nd) - v(su);
    let angle = |k: usize| estimates[k].to_radians();
    let h_of = |k: usize| ordinates[k].h;
    let z_of = |k: usize| ordinates[k].z;
    let (sin_i, cos_i) = i_deg.to_radians().sin_cos();
    let hemisphere = hemisphere_of(i_deg);
    let inc_s0 = -hemisphere * offset_sum(&angle) / 4.0 * f_nt
        - (offset_sum(&h_of) * sin_i - offset_sum(&z_of) * cos_i) / 4.0;
    let inc_epsilon_z = (-tilt_sum(&angle) / 4.0
        - (tilt_sum(&h_of) * sin_i - tilt_sum(&z_of) * cos_i) / (4.0 * f_nt))
        * (f_nt * sin_i);
    Collimation {
        dec_s0: combine([eu, -wd, ed, -wu]),
        dec_delta_h: combine([-eu, -wd, ed, wu]),
        dec_epsilon_z: combine([eu, -wd, -ed, wu]),
        inc_s0,
        inc_epsilon_z,
    }
}
