//! `readings.json` (every DI reading with its absolutes, baselines, collimation, spot, or
//! why it was not evaluated) and `spots.csv` (the evaluated spots, in the spot CSV grammar).

use crate::inputs::readings::Evaluated;
use geomag_calibration::di::Position;
use geomag_messages::time::format_iso;
use geomag_messages::AbsoluteSpot;
use serde::Serialize;

/// The reading list.
pub const READINGS_JSON: &str = "readings.json";
/// The evaluated spots.
pub const SPOTS_CSV: &str = "spots.csv";

#[derive(Serialize)]
struct AbsoluteJson {
    element: &'static str,
    absolute: f64,
    baseline: f64,
    start: String,
    end: String,
}

#[derive(Serialize)]
struct CollimationJson {
    dec_s0: f64,
    dec_delta_h: f64,
    dec_epsilon_z: f64,
    inc_s0: f64,
    inc_epsilon_z: f64,
}

#[derive(Serialize)]
struct SpotJson {
    time: String,
    x: f64,
    y: f64,
    z: f64,
    f: f64,
}

#[derive(Serialize)]
struct ReadingJson {
    /// The first WestDown pointing (null when the reading could not be read that far).
    time: Option<String>,
    station: String,
    pier: String,
    file: String,
    reading: usize,
    frame: &'static str,
    #[serde(skip_serializing_if = "Option::is_none")]
    pier_correction_nt: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    absolutes: Option<Vec<AbsoluteJson>>,
    #[serde(skip_serializing_if = "Option::is_none")]
    inclination_deg: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    f_nt: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    hemisphere: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    scale_value: Option<Option<f64>>,
    #[serde(skip_serializing_if = "Option::is_none")]
    collimation: Option<Option<CollimationJson>>,
    #[serde(skip_serializing_if = "Option::is_none")]
    spot: Option<SpotJson>,
    /// The raw variometer values at the spot's instant (h, e, z as reduced).
    #[serde(skip_serializing_if = "Option::is_none")]
    variometer: Option<[f64; 3]>,
    #[serde(skip_serializing_if = "Option::is_none")]
    error: Option<String>,
}

fn reading_json(e: &Evaluated) -> ReadingJson {
    let first_west_down = e.reading.as_ref().and_then(|r| {
        r.pointings
            .iter()
            .filter(|p| p.position == Position::of_spot(r.collimation))
            .map(|p| p.t_ns)
            .min()
    });
    let mut json = ReadingJson {
        time: first_west_down.map(format_iso),
        station: e.station.clone(),
        pier: e.pier.clone(),
        file: e.file.display().to_string(),
        reading: e.index,
        frame: e.frame.describe(),
        pier_correction_nt: e.reading.as_ref().map(|r| r.pier_correction_nt),
        absolutes: None,
        inclination_deg: None,
        f_nt: None,
        hemisphere: None,
        scale_value: None,
        collimation: None,
        spot: None,
        variometer: None,
        error: None,
    };
    match &e.outcome {
        Err(why) => json.error = Some(why.clone()),
        Ok(r) => {
            let absolute = |element, a: &geomag_calibration::di::Absolute| AbsoluteJson {
                element,
                absolute: a.absolute,
                baseline: a.baseline,
                start: format_iso(a.start_ns),
                end: format_iso(a.end_ns),
            };
            json.time = Some(format_iso(r.spot_ns));
            json.absolutes = Some(vec![
                absolute("D", &r.declination),
                absolute("H", &r.horizontal),
                absolute("Z", &r.vertical),
            ]);
            json.inclination_deg = Some(r.inclination_deg);
            json.f_nt = Some(r.f_nt);
            json.hemisphere = Some(r.hemisphere);
            json.scale_value = Some(r.scale_value);
            json.collimation = Some(r.collimation.map(|c| CollimationJson {
                dec_s0: c.dec_s0,
                dec_delta_h: c.dec_delta_h,
                dec_epsilon_z: c.dec_epsilon_z,
                inc_s0: c.inc_s0,
                inc_epsilon_z: c.inc_epsilon_z,
            }));
            json.spot = Some(SpotJson {
                time: format_iso(r.spot_ns),
                x: r.spot.x_nt,
                y: r.spot.y_nt,
                z: r.spot.z_nt,
                f: r.spot.f_nt,
            });
            json.variometer = Some(r.spot_ordinates.to_array());
        }
    }
    json
}

/// `readings.json`: the readings in input order.
pub fn readings_json(evaluated: &[Evaluated]) -> String {
    let list: Vec<ReadingJson> = evaluated.iter().map(reading_json).collect();
    let mut text = serde_json::to_string_pretty(&list).expect("readings serialise");
    text.push('\n');
    text
}

/// The evaluated readings' spots, in time order.
pub fn spots(evaluated: &[Evaluated], instrument: &str) -> Vec<AbsoluteSpot> {
    let mut spots: Vec<AbsoluteSpot> = evaluated
        .iter()
        .filter_map(|e| e.spot(instrument))
        .collect();
    spots.sort_by_key(|s| s.t_ns);
    spots
}

/// `spots.csv`: `time,x,y,z,f,instrument,pier`, x, y, z restated at `time` and f their
/// magnitude.
pub fn spots_csv(spots: &[AbsoluteSpot]) -> String {
    geomag_formats::csv::write_spots_with_instrument(spots)
}
