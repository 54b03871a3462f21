//! Where the in-process replay's time goes, stage by stage.

use super::*;

/// Where the pipeline's time goes: each stage of the in-process replay run alone on one
/// thread over the same session (ns per variometer sample).
#[derive(Debug, Clone, Copy)]
pub struct Stages {
    /// Decoding the input payloads.
    pub decode: f64,
    /// The calibration state machine (pairing, fits, correction).
    pub calibrate: f64,
    /// Encoding the node's outputs.
    pub encode: f64,
    /// The recorder's work for inputs and outputs: reading the log time (checking the
    /// payload), MCAP write with zstd chunks.
    pub record: f64,
}

/// Measures [`Stages`] over `selection`.
///
/// # Errors
/// A payload does not decode, or the MCAP file cannot be written.
pub fn stages(selection: &[Recorded], samples: u64, scratch: &Path) -> Result<Stages> {
    let per = |d: Duration| d.as_nanos() as f64 / samples as f64;
    let t = Instant::now();
    let mut decoded = Vec::with_capacity(selection.len());
    for m in selection {
        decoded.push(AnyMessage::decode(&m.schema, &m.payload)?);
    }
    let decode = per(t.elapsed());
    let t = Instant::now();
    let mut node = Calibrator::new(crate::calibrator_settings()?);
    let mut outputs = Vec::new();
    for m in decoded {
        match m {
            AnyMessage::VariometerBatch(b) => node.on_variometer(b, &mut outputs),
            AnyMessage::AbsoluteSpot(s) => node.on_spot(s, &mut outputs),
            _ => {}
        }
    }
    let calibrate = per(t.elapsed());
    let t = Instant::now();
    let mut encoded: Vec<(String, String, Vec<u8>)> = Vec::with_capacity(outputs.len());
    for o in &outputs {
        encoded.push(match o {
            Output::Matrix(m) => (
                m.topic().key(),
                geomag_messages::CalibrationMatrix::schema(),
                codec::encode(m)?,
            ),
            Output::Baseline(m) => (
                m.topic().key(),
                geomag_messages::BaselinePoint::schema(),
                codec::encode(m)?,
            ),
            Output::Diagnostic(m) => (
                m.topic().key(),
                geomag_messages::Diagnostic::schema(),
                codec::encode(m)?,
            ),
            Output::Corrected(m) => (m.topic().key(), CorrectedBatch::schema(), codec::encode(m)?),
            Output::Minute(m) => (o.topic().key(), CorrectedBatch::schema(), codec::encode(m)?),
            Output::Alert(m) => (
                m.topic().key(),
                geomag_messages::Alert::schema(),
                codec::encode(m)?,
            ),
        });
    }
    let encode = per(t.elapsed());
    let t = Instant::now();
    let mut file = McapFile::create(&scratch.join("stages.mcap"), &BTreeMap::new())?;
    let all = selection
        .iter()
        .map(|m| (m.key.as_str(), m.schema.as_str(), m.payload.as_slice()))
        .chain(
            encoded
                .iter()
                .map(|(k, s, p)| (k.as_str(), s.as_str(), p.as_slice())),
        );
    for (key, schema, payload) in all {
        let log_time_ns = AnyMessage::log_time_of(schema, payload)?;
        file.write(key, schema, log_time_ns, 0, payload)?;
    }
    file.finish()?;
    let record = per(t.elapsed());
    Ok(Stages {
        decode,
        calibrate,
        encode,
        record,
    })
}
