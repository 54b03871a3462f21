//! Declination over the full circle: DI-flux readings simulated from geometry at polar
//! stations (D near 120° and near −150°, steep inclination of either sign) evaluate to their
//! true D, with no fold into (−90°, 90°]; a stated hemisphere signs the inclination residuals
//! and one the evaluated I contradicts is reported.

use geomag_calibration::di::{evaluate, DiError, Ordinates, Position, Reading};
use geomag_calibration::theodolite::{reading, ReadingNoise, Site, Technique, Theodolite};

const START_NS: i64 = 1_750_000_000 * 1_000_000_000;
const PIER_NT: f64 = 1.4;

/// A polar station: declination `d_deg`, inclination `i_deg`, total field `f_nt`, varying
/// by a few nT during the reading.
#[derive(Clone, Copy)]
struct Station {
    d_deg: f64,
    i_deg: f64,
    f_nt: f64,
}

impl Station {
    fn field(self, t_ns: i64) -> [f64; 3] {
        let s = (t_ns - START_NS) as f64 / 1e9;
        let (sin_i, cos_i) = self.i_deg.to_radians().sin_cos();
        let (sin_d, cos_d) = self.d_deg.to_radians().sin_cos();
        let h = self.f_nt * cos_i;
        [
            h * cos_d + 8.0 * (s / 800.0).sin(),
            h * sin_d - 5.0 * (s / 600.0).cos(),
            self.f_nt * sin_i + 7.0 * (s / 1000.0).sin(),
        ]
    }

    /// An HEZ variometer set up in the mean magnetic meridian, its baselines the mean field.
    fn ordinates(self, t_ns: i64) -> Ordinates {
        let [x, y, z] = self.field(t_ns);
        let (sin_d, cos_d) = self.d_deg.to_radians().sin_cos();
        let h0 = self.f_nt * self.i_deg.to_radians().cos();
        Ordinates {
            h: x * cos_d + y * sin_d - h0,
            e: -x * sin_d + y * cos_d,
            z: z - self.f_nt * self.i_deg.to_radians().sin(),
        }
    }

    fn simulated(self, technique: Technique, theodolite: &Theodolite) -> Reading {
        let field = |t| self.field(t);
        let ordinates = |t| self.ordinates(t);
        let scalar = |t| {
            let [x, y, z] = self.field(t);
            (x * x + y * y + z * z).sqrt() - PIER_NT
        };
        let site = Site {
            field: &field,
            ordinates: &ordinates,
            scalar: &scalar,
            pier_correction_nt: PIER_NT,
        };
        reading(
            theodolite,
            technique,
            &site,
            START_NS,
            true,
            ReadingNoise::default(),
            &mut || 0.0,
        )
    }
}

/// `a − b` in (−180°, 180°].
fn angle_between(a: f64, b: f64) -> f64 {
    let r = (a - b).rem_euclid(360.0);
    if r > 180.0 {
        r - 360.0
    } else {
        r
    }
}

/// D at the spot and over the declination pointings within 1e-4° of the truth, I too.
fn assert_true_declination(station: Station, technique: Technique, theodolite: &Theodolite) {
    let r = station.simulated(technique, theodolite);
    let e = evaluate(&r).unwrap();
    let truth = station.field(e.spot_ns);
    let d_true = truth[1].atan2(truth[0]).to_degrees();
    let i_true = truth[2].atan2(truth[0].hypot(truth[1])).to_degrees();
    let d_error = angle_between(e.spot.d_deg, d_true);
    let i_error = e.spot.i_deg - i_true;
    println!(
        "D {:.1}°, I {:.1}°, {technique:?}: D error {:.2e}°, I error {:.2e}°, D baseline {:.4}°",
        station.d_deg, station.i_deg, d_error, i_error, e.baselines.d_deg
    );
    assert!(
        d_error.abs() < 1e-4,
        "D {} vs the truth {d_true}",
        e.spot.d_deg
    );
    assert!(
        i_error.abs() < 1e-4,
        "I {} vs the truth {i_true}",
        e.spot.i_deg
    );
    assert!(
        (-180.0..=180.0).contains(&e.spot.d_deg),
        "D {} outside (−180°, 180°]",
        e.spot.d_deg
    );
    // The spot is the field: X, Y from the unfolded D.
    for c in 0..3 {
        let got = [e.spot.x_nt, e.spot.y_nt, e.spot.z_nt][c];
        assert!(
            (got - truth[c]).abs() < 0.05,
            "component {c}: {got} vs {}",
            truth[c]
        );
    }
    assert_eq!(e.hemisphere, station.i_deg.signum());
    assert!(e.hemisphere_disagreement.is_none());
}

#[test]
fn a_polar_reading_near_120_degrees_evaluates_to_its_declination() {
    let station = Station {
        d_deg: 120.3,
        i_deg: 86.2,
        f_nt: 57_400.0,
    };
    let theodolite = Theodolite::default();
    assert_true_declination(station, Technique::Null, &theodolite);
    assert_true_declination(station, Technique::Residual { off_deg: 0.05 }, &theodolite);
}

#[test]
fn a_polar_reading_near_minus_150_degrees_evaluates_to_its_declination() {
    let station = Station {
        d_deg: -150.4,
        i_deg: -81.7,
        f_nt: 61_200.0,
    };
    let theodolite = Theodolite {
        mark_azimuth_deg: 37.25,
        circle_zero_deg: 311.6,
        ..Theodolite::default()
    };
    assert_true_declination(station, Technique::Null, &theodolite);
    assert_true_declination(station, Technique::Residual { off_deg: -0.04 }, &theodolite);
}

/// Every declination the circle can show, at a mid-latitude and a polar inclination.
#[test]
fn every_declination_around_the_circle_is_its_own() {
    for d in (-175..=180).step_by(25) {
        for i in [62.0, -74.0, 88.0] {
            let station = Station {
                d_deg: f64::from(d),
                i_deg: i,
                f_nt: 52_000.0,
            };
            assert_true_declination(station, Technique::Null, &Theodolite::default());
        }
    }
}

#[test]
fn a_stated_hemisphere_signs_the_residuals_and_a_contradiction_is_reported() {
    let station = Station {
        d_deg: -150.4,
        i_deg: -81.7,
        f_nt: 61_200.0,
    };
    let technique = Technique::Residual { off_deg: 0.05 };
    let mut r = station.simulated(technique, &Theodolite::default());
    r.hemisphere = Some(-1.0);
    let stated = evaluate(&r).unwrap();
    r.hemisphere = None;
    let told = evaluate(&r).unwrap();
    assert!(stated.hemisphere_disagreement.is_none());
    assert_eq!(stated.inclination_deg, told.inclination_deg);
    assert_eq!(stated.hemisphere, -1.0);
    // The wrong hemisphere: the residuals are signed by it (their errors cancel over the
    // four positions here, equal residuals), and the reading says so.
    r.hemisphere = Some(1.0);
    let wrong = evaluate(&r).unwrap();
    assert_eq!(wrong.hemisphere, 1.0);
    let text = wrong.hemisphere_disagreement.expect("a disagreement");
    assert!(
        text.contains("northern hemisphere") && text.contains("I is -81.7"),
        "{text}"
    );
}

/// East and west swapped on one face put magnetic north half a turn apart: refused, naming
/// the positions, rather than averaged into a direction nobody measured.
#[test]
fn declination_positions_half_a_turn_apart_are_refused() {
    let station = Station {
        d_deg: 120.3,
        i_deg: 86.2,
        f_nt: 57_400.0,
    };
    let mut r = station.simulated(Technique::Null, &Theodolite::default());
    for p in &mut r.pointings {
        if p.position == Position::EastUp {
            p.position = Position::WestDown;
        } else if p.position == Position::WestDown {
            p.position = Position::EastUp;
        }
    }
    match evaluate(&r) {
        Err(DiError::HalfTurn { .. }) => {}
        other => panic!("{other:?}"),
    }
}
