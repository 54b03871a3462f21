//! ImagCDF 1.3 (INTERMAGNET's CDF exchange format), written and read in memory without the
//! NASA C library: a single-file, uncompressed CDF version 3 with little-endian (IBMPC) values,
//! global attributes, one `DataTimes` zVariable (CDF_TT2000) and one `GeomagneticField<E>`
//! zVariable (CDF_DOUBLE, FILLVAL 99999.0) per element, with their variable attributes.
//!
//! CDF records (all fields big-endian, offsets 8 bytes): the CDR, the GDR, each attribute's
//! ADR followed by its entries (AEDRs), each zVariable's VDR followed by one VXR and one VVR.
//! The reader reads such files, and those the CDF library writes with GZIP compression, of the
//! whole file (a CCR) or per variable (CVVRs), as the manual's example is.
//!
//! TT2000 counts SI nanoseconds from 2000-01-01T12:00:00 TT, leap seconds included:
//! `tt2000 = (unix − 2000-01-01T12:00:00Z) + ΔAT + 32.184 s`, ΔAT = TAI − UTC from the table
//! below (37 s since 2017-01-01). Instants before 1972 (no integral ΔAT) are refused.

use crate::FormatError;
use geomag_messages::time::{days_from_civil, NANOS_PER_DAY, NANOS_PER_SECOND};

/// The fill value of every data variable.
pub const FILL: f64 = 99999.0;
/// `LeapSecondLastUpdated`: the day after the last leap second of the table.
pub const LEAP_SECONDS_UPDATED: i32 = 20170101;

const CDF_INT4: i32 = 4;
const CDF_INT8: i32 = 8;
const CDF_DOUBLE: i32 = 45;
const CDF_TT2000: i32 = 33;
const CDF_CHAR: i32 = 51;
const IBMPC: i32 = 6;

/// TAI − UTC (s) from each date on (year, month, day).
const LEAP_SECONDS: [(i64, u32, u32, i64); 28] = [
    (1972, 1, 1, 10),
    (1972, 7, 1, 11),
    (1973, 1, 1, 12),
    (1974, 1, 1, 13),
    (1975, 1, 1, 14),
    (1976, 1, 1, 15),
    (1977, 1, 1, 16),
    (1978, 1, 1, 17),
    (1979, 1, 1, 18),
    (1980, 1, 1, 19),
    (1981, 7, 1, 20),
    (1982, 7, 1, 21),
    (1983, 7, 1, 22),
    (1985, 7, 1, 23),
    (1988, 1, 1, 24),
    (1990, 1, 1, 25),
    (1991, 1, 1, 26),
    (1992, 7, 1, 27),
    (1993, 7, 1, 28),
    (1994, 7, 1, 29),
    (1996, 1, 1, 30),
    (1997, 7, 1, 31),
    (1999, 1, 1, 32),
    (2006, 1, 1, 33),
    (2009, 1, 1, 34),
    (2012, 7, 1, 35),
    (2015, 7, 1, 36),
    (2017, 1, 1, 37),
];

/// 2000-01-01T12:00:00Z in Unix ns.
const J2000_NOON_UNIX_NS: i64 = 946_728_000 * NANOS_PER_SECOND;
/// TT − TAI (ns).
const TT_MINUS_TAI_NS: i64 = 32_184_000_000;

/// TAI − UTC (s) at a Unix instant; `None` before 1972.
fn delta_at(unix_ns: i64) -> Option<i64> {
    LEAP_SECONDS
        .iter()
        .rev()
        .find(|(y, m, d, _)| unix_ns >= days_from_civil(*y, *m, *d) * NANOS_PER_DAY)
        .map(|l| l.3)
}

/// The TT2000 value of a Unix instant (ns since the epoch, UTC).
///
/// # Errors
/// An instant before 1972-01-01, where UTC had no integral offset from TAI.
pub fn tt2000(unix_ns: i64) -> Result<i64, String> {
    let dat = delta_at(unix_ns).ok_or_else(|| {
        format!(
            "{}: TT2000 is written from 1972 on",
            geomag_messages::time::format_iso(unix_ns)
        )
    })?;
    Ok(unix_ns - J2000_NOON_UNIX_NS + dat * NANOS_PER_SECOND + TT_MINUS_TAI_NS)
}

/// The Unix instant of a TT2000 value (instants in a leap second map to the second after).
pub fn from_tt2000(tt: i64) -> i64 {
    // Try the offsets from the newest: the first consistent one is right.
    let base = tt + J2000_NOON_UNIX_NS - TT_MINUS_TAI_NS;
    for (_, _, _, dat) in LEAP_SECONDS.iter().rev() {
        let unix = base - dat * NANOS_PER_SECOND;
        if delta_at(unix) == Some(*dat) {
            return unix;
        }
    }
    base - 10 * NANOS_PER_SECOND
}

/// An attribute entry's value.
#[derive(Debug, Clone, PartialEq)]
pub enum Value {
    /// CDF_CHAR.
    Text(String),
    /// CDF_DOUBLE.
    Double(f64),
    /// CDF_TT2000, held as Unix ns.
    Time(i64),
    /// CDF_INT4 (read also from the smaller integer types).
    Int(i32),
    /// CDF_INT8 (read also from CDF_UINT4).
    Long(i64),
}

/// A data variable: `GeomagneticField<E>` and its values (NaN for missing).
#[derive(Debug, Clone, PartialEq)]
pub struct Element {
    /// The element code (`X`, `H`, `D`, `S`, `G`, …).
    pub code: String,
    /// One value per time (nT, or degrees for D and I).
    pub values: Vec<f64>,
    /// Its own times (Unix ns) when they are not the file's [`ImagCdf::times_ns`]: a scalar
    /// at its own rate (`GeomagneticScalarTimes`).
    pub times_ns: Option<Vec<i64>>,
}

/// A `Temperature<N>` variable (°C, NaN for missing).
#[derive(Debug, Clone, PartialEq)]
pub struct Temperature {
    /// Where it was measured: its FIELDNAM after `Temperature `.
    pub location: String,
    /// One value per time.
    pub values: Vec<f64>,
    /// Its own times when they are not the file's (`Temperature<N>Times`).
    pub times_ns: Option<Vec<i64>>,
}

/// An ImagCDF file's contents.
#[derive(Debug, Clone, PartialEq)]
pub struct ImagCdf {
    /// Global attributes in order, each with its entries.
    pub global: Vec<(String, Vec<Value>)>,
    /// The vector's sample times (Unix ns): `DataTimes`, or `GeomagneticVectorTimes`
    /// when some variable has its own.
    pub times_ns: Vec<i64>,
    /// The data variables, in order.
    pub elements: Vec<Element>,
    /// The temperatures, in order (`Temperature1`, `Temperature2`, …).
    pub temperatures: Vec<Temperature>,
}

impl ImagCdf {
    /// The first entry of a global attribute.
    pub fn attribute(&self, name: &str) -> Option<&Value> {
        self.global
            .iter()
            .find(|(n, _)| n == name)
            .and_then(|(_, v)| v.first())
    }

    /// The times of an element: its own, or the file's.
    pub fn times_of<'a>(&'a self, element: &'a Element) -> &'a [i64] {
        element.times_ns.as_deref().unwrap_or(&self.times_ns)
    }

    /// The first entry of a text attribute.
    pub fn text(&self, name: &str) -> Option<&str> {
        match self.attribute(name) {
            Some(Value::Text(t)) => Some(t),
            _ => None,
        }
    }
}

/// The unit of an element's values.
fn units(code: &str) -> &'static str {
    match code {
        "D" | "I" => "Degrees of arc",
        _ => "nT",
    }
}

fn be32(out: &mut Vec<u8>, v: i32) {
    out.extend_from_slice(&v.to_be_bytes());
}

fn be64(out: &mut Vec<u8>, v: i64) {
    out.extend_from_slice(&v.to_be_bytes());
}

fn name256(out: &mut Vec<u8>, name: &str) {
    let mut field = [0u8; 256];
    let bytes = name.as_bytes();
    field[..bytes.len().min(256)].copy_from_slice(&bytes[..bytes.len().min(256)]);
    out.extend_from_slice(&field);
}

/// A value's CDF type, element count and little-endian bytes.
fn encode_value(v: &Value) -> Result<(i32, i32, Vec<u8>), String> {
    Ok(match v {
        Value::Text(t) => (CDF_CHAR, t.len().max(1) as i32, {
            let mut b = t.as_bytes().to_vec();
            if b.is_empty() {
                b.push(b' ');
            }
            b
        }),
        Value::Double(d) => (CDF_DOUBLE, 1, d.to_le_bytes().to_vec()),
        Value::Time(t) => (CDF_TT2000, 1, tt2000(*t)?.to_le_bytes().to_vec()),
        Value::Int(i) => (CDF_INT4, 1, i.to_le_bytes().to_vec()),
        Value::Long(i) => (CDF_INT8, 1, i.to_le_bytes().to_vec()),
    })
}

/// An attribute as written: its name, whether it is global, its entries `(number, value)` (an
/// entry number, or for a variable attribute the variable's number).
type Attribute = (String, bool, Vec<(i32, Value)>);

/// One AEDR. `next` is patched later.
fn aedr(kind: i32, attr: i32, num: i32, value: &Value) -> Result<Vec<u8>, String> {
    let (data_type, elems, bytes) = encode_value(value)?;
    let mut r = Vec::new();
    be64(&mut r, 56 + bytes.len() as i64);
    be32(&mut r, kind);
    be64(&mut r, 0); // AEDRnext
    be32(&mut r, attr);
    be32(&mut r, data_type);
    be32(&mut r, num);
    be32(&mut r, elems);
    be32(&mut r, 0); // NumStrings
    be32(&mut r, 0);
    be32(&mut r, 0);
    be32(&mut r, -1);
    be32(&mut r, -1);
    r.extend_from_slice(&bytes);
    Ok(r)
}

fn patch64(out: &mut [u8], at: usize, v: i64) {
    out[at..at + 8].copy_from_slice(&v.to_be_bytes());
}

/// The file's bytes.
///
/// # Errors
/// A time before 1972 (TT2000), an element whose values do not match the times in number,
/// or no sample.
pub fn write(file: &ImagCdf) -> Result<Vec<u8>, FormatError> {
    let err = |m: String| FormatError::at(0, None, m);
    if file.times_ns.is_empty() {
        return Err(err("no sample to write".into()));
    }
    for e in &file.elements {
        let times = file.times_of(e);
        if e.values.len() != times.len() {
            return Err(err(format!(
                "element {}: {} values for {} times",
                e.code,
                e.values.len(),
                times.len()
            )));
        }
    }
    for (k, t) in file.temperatures.iter().enumerate() {
        let times = t.times_ns.as_deref().unwrap_or(&file.times_ns);
        if t.values.len() != times.len() {
            return Err(err(format!(
                "Temperature{}: {} values for {} times",
                k + 1,
                t.values.len(),
                times.len()
            )));
        }
    }
    // The time variables: DataTimes when every variable has the file's times; otherwise
    // GeomagneticVectorTimes, GeomagneticScalarTimes (the scalars' own, one set) and
    // Temperature<N>Times.
    let separate = file.elements.iter().any(|e| e.times_ns.is_some())
        || file.temperatures.iter().any(|t| t.times_ns.is_some());
    let main_name = if separate {
        "GeomagneticVectorTimes"
    } else {
        "DataTimes"
    };
    let mut time_variables: Vec<(String, &[i64])> = vec![(main_name.into(), &file.times_ns)];
    let mut scalar_times: Option<&[i64]> = None;
    for e in &file.elements {
        if let Some(own) = &e.times_ns {
            match scalar_times {
                None => {
                    scalar_times = Some(own);
                    time_variables.push(("GeomagneticScalarTimes".into(), own));
                }
                Some(s) if s == own.as_slice() => {}
                Some(_) => {
                    return Err(err(format!(
                        "element {}: a second set of scalar times (one GeomagneticScalarTimes)",
                        e.code
                    )))
                }
            }
        }
    }
    // Each data variable: (name, its time variable, per-variable attribute values).
    let mut data: Vec<(String, String, [Value; 8], &[f64])> = Vec::new();
    let depend_of = |own: &Option<Vec<i64>>, name: &str| match own {
        Some(_) => name.to_string(),
        None => main_name.to_string(),
    };
    for e in &file.elements {
        let (min, max) = if e.code == "D" || e.code == "I" {
            (-360.0, 360.0)
        } else {
            (-88880.0, 88880.0)
        };
        data.push((
            format!("GeomagneticField{}", e.code),
            depend_of(&e.times_ns, "GeomagneticScalarTimes"),
            [
                Value::Text(String::new()),
                Value::Text("time_series".into()),
                Value::Text(e.code.clone()),
                Value::Double(FILL),
                Value::Double(min),
                Value::Double(max),
                Value::Text(format!("Geomagnetic Field Element {}", e.code)),
                Value::Text(units(&e.code).into()),
            ],
            &e.values,
        ));
    }
    for (k, t) in file.temperatures.iter().enumerate() {
        let name = format!("Temperature{}", k + 1);
        let times_name = format!("{name}Times");
        if let Some(own) = &t.times_ns {
            time_variables.push((times_name.clone(), own));
        }
        data.push((
            name.clone(),
            depend_of(&t.times_ns, &times_name),
            [
                Value::Text(String::new()),
                Value::Text("time_series".into()),
                Value::Text(name),
                Value::Double(FILL),
                Value::Double(-273.15),
                Value::Double(200.0),
                Value::Text(format!("Temperature {}", t.location)),
                Value::Text("Celsius".into()),
            ],
            &t.values,
        ));
    }
    for d in &mut data {
        d.2[0] = Value::Text(d.1.clone());
    }
    let first_data = time_variables.len() as i32;
    let mut out = Vec::new();
    out.extend_from_slice(&0xCDF3_0001u32.to_be_bytes());
    out.extend_from_slice(&0x0000_FFFFu32.to_be_bytes());
    // CDR.
    be64(&mut out, 312);
    be32(&mut out, 1);
    be64(&mut out, 320); // GDR offset
    be32(&mut out, 3); // version
    be32(&mut out, 9); // release
    be32(&mut out, IBMPC);
    be32(&mut out, 3); // row majority, single file
    be32(&mut out, 0);
    be32(&mut out, 0);
    be32(&mut out, 0); // increment
    be32(&mut out, 3); // identifier
    be32(&mut out, -1);
    name256(&mut out, "Common Data Format (CDF)\nwritten by geomag\n");
    // GDR, its heads and eof patched below.
    let gdr = out.len();
    be64(&mut out, 84);
    be32(&mut out, 2);
    be64(&mut out, 0); // rVDRhead
    be64(&mut out, 0); // zVDRhead
    be64(&mut out, 0); // ADRhead
    be64(&mut out, 0); // eof
    be32(&mut out, 0); // NrVars
    let variable_attributes = [
        "DEPEND_0",
        "DISPLAY_TYPE",
        "LABLAXIS",
        "FILLVAL",
        "VALIDMIN",
        "VALIDMAX",
        "FIELDNAM",
        "UNITS",
    ];
    be32(
        &mut out,
        (file.global.len() + variable_attributes.len()) as i32,
    );
    be32(&mut out, -1); // rMaxRec
    be32(&mut out, 0); // rNumDims
    be32(&mut out, first_data + data.len() as i32); // NzVars
    be64(&mut out, 0); // UIRhead
    be32(&mut out, 0);
    be32(&mut out, LEAP_SECONDS_UPDATED);
    be32(&mut out, -1);
    // Attributes: global, then variable ones (an entry per data variable, numbered by it).
    let mut previous_adr: Option<usize> = None;
    let attributes: Vec<Attribute> = file
        .global
        .iter()
        .map(|(n, values)| {
            let entries = values
                .iter()
                .enumerate()
                .map(|(k, v)| (k as i32, v.clone()))
                .collect();
            (n.clone(), true, entries)
        })
        .chain(variable_attributes.iter().enumerate().map(|(a, n)| {
            let entries = data
                .iter()
                .enumerate()
                .map(|(k, d)| (first_data + k as i32, d.2[a].clone()))
                .collect();
            (n.to_string(), false, entries)
        }))
        .collect();
    for (number, (name, global, entries)) in attributes.iter().enumerate() {
        let adr = out.len();
        match previous_adr {
            Some(p) => patch64(&mut out, p + 12, adr as i64),
            None => patch64(&mut out, gdr + 28, adr as i64),
        }
        previous_adr = Some(adr);
        let max = entries.iter().map(|e| e.0).max().unwrap_or(-1);
        be64(&mut out, 324);
        be32(&mut out, 4);
        be64(&mut out, 0); // ADRnext
        be64(&mut out, 0); // AgrEDRhead
        be32(&mut out, if *global { 1 } else { 2 });
        be32(&mut out, number as i32);
        be32(&mut out, if *global { entries.len() as i32 } else { 0 });
        be32(&mut out, if *global { max } else { -1 });
        be32(&mut out, 0);
        be64(&mut out, 0); // AzEDRhead
        be32(&mut out, if *global { 0 } else { entries.len() as i32 });
        be32(&mut out, if *global { -1 } else { max });
        be32(&mut out, -1);
        name256(&mut out, name);
        let mut previous_entry: Option<usize> = None;
        for (num, value) in entries {
            let at = out.len();
            match previous_entry {
                Some(p) => patch64(&mut out, p + 12, at as i64),
                None => patch64(&mut out, adr + if *global { 20 } else { 48 }, at as i64),
            }
            previous_entry = Some(at);
            let kind = if *global { 5 } else { 9 };
            out.extend(aedr(kind, number as i32, *num, value).map_err(err)?);
        }
    }
    // zVariables: the times, then the data.
    let mut variables: Vec<(String, i32, Vec<u8>)> = Vec::new();
    for (name, times) in &time_variables {
        let bytes: Vec<u8> = times
            .iter()
            .map(|t| tt2000(*t).map(|v| v.to_le_bytes()))
            .collect::<Result<Vec<_>, _>>()
            .map_err(err)?
            .concat();
        variables.push((name.clone(), CDF_TT2000, bytes));
    }
    for (name, _, _, values) in &data {
        let bytes: Vec<u8> = values
            .iter()
            .flat_map(|v| (if v.is_finite() { *v } else { FILL }).to_le_bytes())
            .collect();
        variables.push((name.clone(), CDF_DOUBLE, bytes));
    }
    let mut previous_vdr: Option<usize> = None;
    for (number, (name, data_type, bytes)) in variables.iter().enumerate() {
        let records = (bytes.len() / 8) as i32;
        let vdr = out.len();
        match previous_vdr {
            Some(p) => patch64(&mut out, p + 12, vdr as i64),
            None => patch64(&mut out, gdr + 20, vdr as i64),
        }
        previous_vdr = Some(vdr);
        let vdr_size = 344;
        let vxr = vdr + vdr_size;
        let vvr = vxr + 44;
        be64(&mut out, vdr_size as i64);
        be32(&mut out, 8);
        be64(&mut out, 0); // VDRnext
        be32(&mut out, *data_type);
        be32(&mut out, records - 1); // MaxRec
                                     // A variable without records has no VXR.
        let head = if records == 0 { 0 } else { vxr as i64 };
        be64(&mut out, head);
        be64(&mut out, head);
        be32(&mut out, 1); // record variance
        be32(&mut out, 0); // sparse records
        be32(&mut out, 0);
        be32(&mut out, -1);
        be32(&mut out, -1);
        be32(&mut out, 1); // NumElems
        be32(&mut out, number as i32);
        be64(&mut out, -1); // CPRorSPRoffset
        be32(&mut out, 0); // BlockingFactor
        name256(&mut out, name);
        be32(&mut out, 0); // zNumDims
        if records == 0 {
            continue;
        }
        // VXR: one entry.
        be64(&mut out, 44);
        be32(&mut out, 6);
        be64(&mut out, 0);
        be32(&mut out, 1);
        be32(&mut out, 1);
        be32(&mut out, 0);
        be32(&mut out, records - 1);
        be64(&mut out, vvr as i64);
        // VVR.
        be64(&mut out, 12 + bytes.len() as i64);
        be32(&mut out, 7);
        out.extend_from_slice(bytes);
    }
    let eof = out.len() as i64;
    patch64(&mut out, gdr + 36, eof);
    Ok(out)
}

/// The most bytes a compressed file or a compressed variable may inflate to (1 GiB: a month
/// of 1-s data in eight variables is some 170 MB).
pub const MAX_UNCOMPRESSED: usize = 1 << 30;

/// A big-endian field of a record (`None` past the end of the file).
fn be_i32(bytes: &[u8], at: usize) -> Option<i32> {
    Some(i32::from_be_bytes(
        bytes.get(at..at.checked_add(4)?)?.try_into().ok()?,
    ))
}

fn be_i64(bytes: &[u8], at: usize) -> Option<i64> {
    Some(i64::from_be_bytes(
        bytes.get(at..at.checked_add(8)?)?.try_into().ok()?,
    ))
}

fn fault(message: impl Into<String>) -> FormatError {
    FormatError::at(0, None, message)
}

/// Inflates GZIP data, refusing to go beyond `limit` bytes.
fn gunzip(data: &[u8], limit: usize, what: &str) -> Result<Vec<u8>, FormatError> {
    use std::io::Read;
    let mut out = Vec::new();
    flate2::read::GzDecoder::new(data)
        .take(limit as u64 + 1)
        .read_to_end(&mut out)
        .map_err(|e| fault(format!("{what}: GZIP: {e}")))?;
    if out.len() > limit {
        return Err(fault(format!("{what}: inflates beyond its {limit} bytes")));
    }
    Ok(out)
}

/// A whole-file compressed CDF (CCR after the magic numbers) as the uncompressed file: the
/// CCR's declared uncompressed size, at most [`MAX_UNCOMPRESSED`], bounds the inflation.
fn uncompressed_file(bytes: &[u8]) -> Result<Vec<u8>, FormatError> {
    let ends = || fault("the compressed file ends early");
    let record = usize::try_from(be_i64(bytes, 8).ok_or_else(ends)?).map_err(|_| ends())?;
    if be_i32(bytes, 16) != Some(10) {
        return Err(fault("a compressed CDF without its CCR"));
    }
    let cpr = usize::try_from(be_i64(bytes, 20).ok_or_else(ends)?).map_err(|_| ends())?;
    let declared = be_i64(bytes, 28).ok_or_else(ends)?;
    let declared = usize::try_from(declared)
        .ok()
        .filter(|d| *d <= MAX_UNCOMPRESSED)
        .ok_or_else(|| {
            fault(format!(
                "CCR: an uncompressed size of {declared} bytes (at most {MAX_UNCOMPRESSED} read)"
            ))
        })?;
    let method = be_i32(bytes, cpr.saturating_add(12)).ok_or_else(ends)?;
    if method != 5 {
        return Err(fault(format!(
            "CDF compression {method}: only GZIP (5) is read"
        )));
    }
    let data = bytes
        .get(8 + 32..8usize.saturating_add(record))
        .ok_or_else(ends)?;
    let mut file = Vec::new();
    file.extend_from_slice(&0xCDF3_0001u32.to_be_bytes());
    file.extend_from_slice(&0x0000_FFFFu32.to_be_bytes());
    file.extend(gunzip(data, declared, "the compressed file")?);
    Ok(file)
}

/// The bytes of one value of a CDF data type (`None`: a type not read).
fn type_size(data_type: i32) -> Option<usize> {
    Some(match data_type {
        1 | 11 | 41 | 51 | 52 => 1,
        2 | 12 => 2,
        4 | 14 | 21 | 44 => 4,
        8 | 22 | 31 | 33 | 45 => 8,
        32 => 16,
        _ => return None,
    })
}

/// A numeric value of any CDF number type as f64 (little-endian bytes of [`type_size`]).
fn number_of(data_type: i32, b: &[u8]) -> f64 {
    let a = |n: usize| -> [u8; 8] {
        let mut out = [0u8; 8];
        out[..n].copy_from_slice(&b[..n]);
        out
    };
    match data_type {
        1 => f64::from(b[0] as i8),
        11 | 41 => f64::from(b[0]),
        2 => f64::from(i16::from_le_bytes([b[0], b[1]])),
        12 => f64::from(u16::from_le_bytes([b[0], b[1]])),
        4 => f64::from(i32::from_le_bytes(a(4)[..4].try_into().unwrap_or([0; 4]))),
        14 => f64::from(u32::from_le_bytes(a(4)[..4].try_into().unwrap_or([0; 4]))),
        21 | 44 => f64::from(f32::from_le_bytes(a(4)[..4].try_into().unwrap_or([0; 4]))),
        8 | 33 => i64::from_le_bytes(a(8)) as f64,
        _ => f64::from_le_bytes(a(8)),
    }
}

/// The Unix instant (ns) of a CDF_EPOCH value (ms since 0000-01-01T00:00:00), if in range.
fn from_epoch_ms(ms: f64) -> Option<i64> {
    // 0000-01-01 to 1970-01-01: 719 528 days.
    let unix_ms = ms - 719_528.0 * 86_400_000.0;
    let ns = (unix_ms * 1e6).round();
    (ns.is_finite() && ns.abs() < 9.2e18).then_some(ns as i64)
}

/// A readable instant: 1900 to 2200 (a bit-flipped TT2000 falls outside and is refused).
fn plausible(unix_ns: i64) -> bool {
    const Y1900: i64 = -2_208_988_800 * NANOS_PER_SECOND;
    const Y2200: i64 = 7_258_118_400 * NANOS_PER_SECOND;
    (Y1900..Y2200).contains(&unix_ns)
}

/// The Unix instant of a TT2000 value, `None` for the fill value or an instant outside
/// 1900–2200.
pub fn checked_from_tt2000(tt: i64) -> Option<i64> {
    tt.checked_add(J2000_NOON_UNIX_NS)?;
    if !(-8_000_000_000_000_000_000..8_000_000_000_000_000_000).contains(&tt) {
        return None;
    }
    Some(from_tt2000(tt)).filter(|t| plausible(*t))
}

/// What may still be read: the bytes of uncompressed value records copied, and of
/// compressed ones inflated. A valid file copies each of its value bytes once; a corrupted one
/// that points many entries at the same record stops here instead of filling the memory.
struct Budget {
    copied: usize,
    inflated: usize,
}

/// One zVariable as read.
struct Variable {
    name: String,
    number: i32,
    data_type: i32,
    /// Bytes of one record (one value: ImagCDF variables have no dimensions).
    record_size: usize,
    records: usize,
    raw: Vec<u8>,
}

/// What a variable's values are: its name (for errors), the bytes of a record, the records.
struct Shape<'a> {
    name: &'a str,
    record_size: usize,
    records: usize,
}

/// Reads the values of `records` records of `record_size` bytes that the VXR chain at `vxr`
/// points to: VVRs as they are, CVVRs inflated, nested VXRs followed. Entries must cover the
/// records in order from record 0 (ImagCDF has no sparse records).
fn values_of(
    bytes: &[u8],
    vxr: i64,
    shape: &Shape,
    budget: &mut Budget,
    depth: usize,
    out: &mut Vec<u8>,
) -> Result<(), FormatError> {
    let Shape {
        name,
        record_size,
        records,
    } = *shape;
    let ends = || fault(format!("{name}: its values end early"));
    let at = |v: i64| {
        usize::try_from(v)
            .ok()
            .filter(|v| *v < bytes.len())
            .ok_or_else(|| {
                fault(format!(
                    "{name}: a value record offset {v} outside the file"
                ))
            })
    };
    if depth > 16 {
        return Err(fault(format!("{name}: VXRs nested too deep")));
    }
    let mut vxr = vxr;
    let mut guard = 0usize;
    while vxr != 0 {
        guard += 1;
        if guard > bytes.len() / 28 + 1 {
            return Err(fault(format!("{name}: a VXR chain loops")));
        }
        let x = at(vxr)?;
        let n = usize::try_from(be_i32(bytes, x + 20).ok_or_else(ends)?).map_err(|_| ends())?;
        let used = usize::try_from(be_i32(bytes, x + 24).ok_or_else(ends)?).map_err(|_| ends())?;
        if n.saturating_mul(16) > bytes.len() {
            return Err(ends());
        }
        for k in 0..used.min(n) {
            let first = be_i32(bytes, x + 28 + 4 * k).ok_or_else(ends)?;
            let last = be_i32(bytes, x + 28 + 4 * n + 4 * k).ok_or_else(ends)?;
            let record = at(be_i64(bytes, x + 28 + 8 * n + 8 * k).ok_or_else(ends)?)?;
            let have = out.len() / record_size;
            if first < 0 || last < first || first as usize != have || last as usize >= records {
                return Err(fault(format!(
                    "{name}: a VXR entry for records {first}..={last} where record {have} is next \
                     of {records} (sparse or overlapping records are not read)"
                )));
            }
            let count = (last - first) as usize + 1;
            let size = count * record_size;
            match be_i32(bytes, record + 8).ok_or_else(ends)? {
                7 => {
                    if size > budget.copied {
                        return Err(fault(format!("{name}: more values than the file holds")));
                    }
                    budget.copied -= size;
                    out.extend_from_slice(
                        bytes
                            .get(record + 12..record + 12 + size)
                            .ok_or_else(ends)?,
                    )
                }
                13 => {
                    let csize = usize::try_from(be_i64(bytes, record + 16).ok_or_else(ends)?)
                        .map_err(|_| ends())?;
                    let data = bytes
                        .get(record + 24..record.saturating_add(24).saturating_add(csize))
                        .ok_or_else(ends)?;
                    let block = gunzip(data, size.min(budget.inflated), name)?;
                    budget.inflated -= block.len();
                    out.extend_from_slice(block.get(..size).ok_or_else(ends)?);
                }
                6 => {
                    let before = out.len();
                    values_of(bytes, record as i64, shape, budget, depth + 1, out)?;
                    if out.len() - before != size {
                        return Err(fault(format!(
                            "{name}: a nested VXR for records {first}..={last} holds {} of them",
                            (out.len() - before) / record_size
                        )));
                    }
                }
                other => return Err(fault(format!("{name}: a value record of type {other}"))),
            }
        }
        vxr = be_i64(bytes, x + 12).ok_or_else(ends)?;
    }
    Ok(())
}

/// An attribute entry's values.
fn entry_values(data_type: i32, elems: usize, data: &[u8]) -> Result<Vec<Value>, String> {
    let text = |b: &[u8]| {
        String::from_utf8_lossy(b)
            .trim_end_matches('\0')
            .to_string()
    };
    let size = type_size(data_type).ok_or(format!("attribute data type {data_type} not read"))?;
    let n = if data_type == CDF_CHAR || data_type == 52 {
        elems
    } else {
        elems.saturating_mul(size)
    };
    let slice = data
        .get(..n)
        .ok_or("the file ends within an attribute entry")?;
    if data_type == CDF_CHAR || data_type == 52 {
        return Ok(vec![Value::Text(text(slice))]);
    }
    slice
        .chunks_exact(size)
        .map(|c| {
            Ok(match data_type {
                CDF_TT2000 => {
                    let tt = i64::from_le_bytes(c.try_into().expect("8 bytes"));
                    Value::Time(
                        checked_from_tt2000(tt)
                            .ok_or(format!("a TT2000 value {tt} out of range"))?,
                    )
                }
                31 => Value::Time(
                    from_epoch_ms(number_of(45, c)).ok_or("a CDF_EPOCH value out of range")?,
                ),
                32 => {
                    // EPOCH16: seconds since 0000-01-01 and picoseconds.
                    let s = f64::from_le_bytes(c[..8].try_into().expect("8 bytes"));
                    let ps = f64::from_le_bytes(c[8..].try_into().expect("8 bytes"));
                    let ms = s * 1000.0 + ps / 1e9;
                    Value::Time(from_epoch_ms(ms).ok_or("a CDF_EPOCH16 value out of range")?)
                }
                1 | 2 | 4 | 11 | 12 | 41 => Value::Int(number_of(data_type, c) as i32),
                8 => Value::Long(i64::from_le_bytes(c.try_into().expect("8 bytes"))),
                14 => Value::Long(number_of(14, c) as i64),
                _ => Value::Double(number_of(data_type, c)),
            })
        })
        .collect()
}

/// Reads a CDF version 3 file with little-endian values (what [`write`] writes, and what the
/// CDF library, cdflib and MagPy write, uncompressed or GZIP-compressed): the global
/// attributes, the `GeomagneticField<E>` and `Temperature<N>` variables and their times, each
/// found through its `DEPEND_0` (else by the manual's names: `DataTimes`,
/// `GeomagneticVectorTimes`, `GeomagneticScalarTimes`, `GeomagneticTimes`,
/// `Temperature<N>Times`, `TemperatureTimes`). A variable whose times are not the vector's
/// keeps its own ([`Element::times_ns`]).
///
/// A truncated or corrupted file gives an error, never a panic; what it makes the reader
/// allocate is bounded by its size (a compressed one: by its declared uncompressed size,
/// itself at most [`MAX_UNCOMPRESSED`]).
///
/// # Errors
/// Not a CDF, a big-endian CDF, another compression than GZIP, a record that does not parse
/// (with the offset), values that do not match their times in number.
pub fn read(bytes: &[u8]) -> Result<ImagCdf, FormatError> {
    if bytes.len() < 8 || bytes[..4] != 0xCDF3_0001u32.to_be_bytes() {
        return Err(fault("not a CDF version 3 file"));
    }
    if bytes[4..8] == 0xCCCC_0001u32.to_be_bytes() {
        let file = uncompressed_file(bytes)?;
        if file[4..8] != 0x0000_FFFFu32.to_be_bytes() {
            return Err(fault("the compressed file does not inflate to a CDF"));
        }
        return read_uncompressed(&file, MAX_UNCOMPRESSED);
    }
    if bytes[4..8] != 0x0000_FFFFu32.to_be_bytes() {
        return Err(fault(
            "not a CDF version 3 file (unknown second magic number)",
        ));
    }
    read_uncompressed(bytes, MAX_UNCOMPRESSED)
}

fn read_uncompressed(bytes: &[u8], inflate_limit: usize) -> Result<ImagCdf, FormatError> {
    let early = |at: usize| fault(format!("offset {at}: the file ends early"));
    let i32_at = |at: usize| be_i32(bytes, at).ok_or_else(|| early(at));
    let i64_at = |at: usize| be_i64(bytes, at).ok_or_else(|| early(at));
    let offset = |v: i64| -> Result<usize, FormatError> {
        usize::try_from(v)
            .ok()
            .filter(|v| *v < bytes.len())
            .ok_or_else(|| fault(format!("a record offset {v} outside the file")))
    };
    let text = |b: &[u8]| {
        String::from_utf8_lossy(b)
            .trim_end_matches('\0')
            .to_string()
    };
    let encoding = i32_at(8 + 12 + 8 + 8)?;
    if encoding != IBMPC && encoding != 2 && encoding != 9 {
        return Err(fault(format!(
            "CDF encoding {encoding}: only little-endian values are read"
        )));
    }
    let gdr = offset(i64_at(8 + 12)?)?;
    let z_head = i64_at(gdr + 20)?;
    let adr_head = i64_at(gdr + 28)?;
    // A chain longer than the file has records loops.
    let max_links = bytes.len() / 24 + 1;
    let mut global = Vec::new();
    // Variable attributes: (variable number, attribute name, value).
    let mut variable_attributes: Vec<(i32, String, Value)> = Vec::new();
    let mut next = adr_head;
    let mut links = 0;
    while next != 0 {
        links += 1;
        if links > max_links {
            return Err(fault("the attribute chain loops"));
        }
        let adr = offset(next)?;
        let scope = i32_at(adr + 28)?;
        let name = text(bytes.get(adr + 68..adr + 324).unwrap_or_default());
        let global_scope = scope == 1 || scope == 3;
        let mut entries = Vec::new();
        // Global attributes: the gr entries; variable ones: the z entries (and r entries).
        for head in if global_scope {
            [adr + 20, 0]
        } else {
            [adr + 48, adr + 20]
        } {
            if head == 0 {
                continue;
            }
            let mut entry = i64_at(head)?;
            let mut links = 0;
            while entry != 0 {
                links += 1;
                if links > max_links {
                    return Err(fault(format!("attribute {name}: its entry chain loops")));
                }
                let e = offset(entry)?;
                let data_type = i32_at(e + 24)?;
                let num = i32_at(e + 28)?;
                let elems = usize::try_from(i32_at(e + 32)?).unwrap_or(0);
                let values =
                    entry_values(data_type, elems, bytes.get(e + 56..).unwrap_or_default())
                        .map_err(|m| fault(format!("attribute {name}, entry {num}: {m}")))?;
                if global_scope {
                    entries.extend(values);
                } else if let Some(v) = values.into_iter().next() {
                    variable_attributes.push((num, name.clone(), v));
                }
                entry = i64_at(e + 12)?;
            }
        }
        if global_scope {
            global.push((name, entries));
        }
        next = i64_at(adr + 12)?;
    }
    let mut budget = Budget {
        copied: bytes.len(),
        inflated: inflate_limit,
    };
    let mut variables = Vec::new();
    let mut next = z_head;
    let mut links = 0;
    while next != 0 {
        links += 1;
        if links > max_links {
            return Err(fault("the variable chain loops"));
        }
        let vdr = offset(next)?;
        let data_type = i32_at(vdr + 20)?;
        let records = usize::try_from(i64::from(i32_at(vdr + 24)?) + 1).unwrap_or(0);
        let elems = usize::try_from(i32_at(vdr + 64)?).unwrap_or(0);
        let number = i32_at(vdr + 68)?;
        let name = text(bytes.get(vdr + 84..vdr + 340).unwrap_or_default());
        let dims = i32_at(vdr + 340)?;
        next = i64_at(vdr + 12)?;
        let wanted = name.starts_with("Geomagnetic")
            || name.starts_with("Temperature")
            || name == "DataTimes";
        if !wanted {
            continue; // other variables are the user's own: not read
        }
        let size = type_size(data_type)
            .filter(|_| data_type != CDF_CHAR && data_type != 52 && data_type != 32)
            .ok_or_else(|| {
                fault(format!(
                    "{name}: data type {data_type}, not a number or a time"
                ))
            })?;
        if dims != 0 || elems != 1 {
            return Err(fault(format!(
                "{name}: {dims} dimensions and {elems} elements a record (ImagCDF variables hold one value a record)"
            )));
        }
        let mut raw = Vec::new();
        let shape = Shape {
            name: &name,
            record_size: size,
            records,
        };
        values_of(bytes, i64_at(vdr + 28)?, &shape, &mut budget, 0, &mut raw)?;
        let records = raw.len() / size;
        variables.push(Variable {
            name,
            number,
            data_type,
            record_size: size,
            records,
            raw,
        });
    }
    let depend = |v: &Variable| {
        variable_attributes
            .iter()
            .find(|(n, a, _)| *n == v.number && a == "DEPEND_0")
            .and_then(|(_, _, value)| match value {
                Value::Text(t) => Some(t.trim().to_string()),
                _ => None,
            })
    };
    let fieldnam = |v: &Variable| {
        variable_attributes
            .iter()
            .find(|(n, a, _)| *n == v.number && a == "FIELDNAM")
            .and_then(|(_, _, value)| match value {
                Value::Text(t) => Some(t.trim().to_string()),
                _ => None,
            })
    };
    let fill = |v: &Variable| {
        variable_attributes
            .iter()
            .find(|(n, a, _)| *n == v.number && a == "FILLVAL")
            .and_then(|(_, _, value)| match value {
                Value::Double(d) => Some(*d),
                Value::Int(i) => Some(f64::from(*i)),
                _ => None,
            })
            .unwrap_or(FILL)
    };
    let is_times = |v: &Variable| v.name.ends_with("Times") || v.name == "DataTimes";
    let find = |name: &str| variables.iter().find(|v| v.name == name && is_times(v));
    let data: Vec<&Variable> = variables.iter().filter(|v| !is_times(v)).collect();
    let is_scalar = |code: &str| matches!(code, "S" | "G" | "F");
    let field_code = |v: &Variable| v.name.strip_prefix("GeomagneticField").map(str::to_string);
    // The times of a data variable: its DEPEND_0, else the manual's names.
    let times_of = |v: &Variable| -> Result<&Variable, FormatError> {
        if let Some(d) = depend(v) {
            return find(&d).ok_or_else(|| {
                fault(format!(
                    "{}: DEPEND_0 names {d}, which is not a time variable of the file",
                    v.name
                ))
            });
        }
        let mut names: Vec<String> = Vec::new();
        match field_code(v) {
            Some(code) if is_scalar(&code) => names.push("GeomagneticScalarTimes".into()),
            Some(_) => {}
            None => {
                names.push(format!("{}Times", v.name));
                names.push("TemperatureTimes".into());
            }
        }
        names.extend(["GeomagneticVectorTimes", "GeomagneticTimes", "DataTimes"].map(String::from));
        names.iter().find_map(|n| find(n)).ok_or_else(|| {
            fault(format!(
                "{}: no DEPEND_0 and no time variable for it",
                v.name
            ))
        })
    };
    let mut decoded: Vec<(String, Vec<i64>)> = Vec::new();
    let mut times_ns_of = |t: &Variable| -> Result<Vec<i64>, FormatError> {
        if let Some((_, times)) = decoded.iter().find(|(n, _)| *n == t.name) {
            return Ok(times.clone());
        }
        let times = t
            .raw
            .chunks_exact(t.record_size)
            .enumerate()
            .map(|(k, c)| match t.data_type {
                CDF_TT2000 | 8 => {
                    let tt = i64::from_le_bytes(c.try_into().expect("8 bytes"));
                    checked_from_tt2000(tt).ok_or_else(|| {
                        fault(format!(
                            "{}[{k}]: TT2000 value {tt} is no time of 1900–2200",
                            t.name
                        ))
                    })
                }
                31 => from_epoch_ms(number_of(45, c))
                    .filter(|t| plausible(*t))
                    .ok_or_else(|| {
                        fault(format!("{}[{k}]: a CDF_EPOCH value out of range", t.name))
                    }),
                other => Err(fault(format!(
                    "{}: data type {other}, not CDF_TT2000",
                    t.name
                ))),
            })
            .collect::<Result<Vec<i64>, FormatError>>()?;
        if let Some(k) = times.windows(2).position(|w| w[1] <= w[0]) {
            return Err(fault(format!(
                "{}[{}]: times do not increase",
                t.name,
                k + 1
            )));
        }
        decoded.push((t.name.clone(), times.clone()));
        Ok(times)
    };
    // The file's times: those of the vector (the first element not a scalar), else the first
    // data variable's, else the manual's names.
    let main = data
        .iter()
        .find(|v| field_code(v).is_some_and(|c| !is_scalar(&c)))
        .or_else(|| data.iter().find(|v| field_code(v).is_some()))
        .map(|v| times_of(v))
        .transpose()?
        .or_else(|| {
            ["DataTimes", "GeomagneticVectorTimes", "GeomagneticTimes"]
                .iter()
                .find_map(|n| find(n))
        });
    let main_name = main.map(|m| m.name.clone());
    let times_ns = match main {
        Some(m) => times_ns_of(m)?,
        None => Vec::new(),
    };
    let mut elements = Vec::new();
    let mut temperatures = Vec::new();
    for v in &data {
        let t = times_of(v)?;
        if t.records != v.records {
            return Err(fault(format!(
                "{}: {} values for the {} times of {}",
                v.name, v.records, t.records, t.name
            )));
        }
        let own = (Some(&t.name) != main_name.as_ref())
            .then(|| times_ns_of(t))
            .transpose()?;
        let fill = fill(v);
        let values: Vec<f64> = v
            .raw
            .chunks_exact(v.record_size)
            .map(|c| {
                let x = number_of(v.data_type, c);
                if x.is_nan() || x == fill || x.abs() >= FILL {
                    f64::NAN
                } else {
                    x
                }
            })
            .collect();
        if let Some(code) = field_code(v) {
            elements.push(Element {
                code,
                values,
                times_ns: own,
            });
        } else if v.name.starts_with("Temperature") {
            let location = fieldnam(v)
                .map(|f| {
                    f.strip_prefix("Temperature")
                        .unwrap_or(&f)
                        .trim()
                        .to_string()
                })
                .unwrap_or_default();
            temperatures.push(Temperature {
                location,
                values,
                times_ns: own,
            });
        }
    }
    Ok(ImagCdf {
        global,
        times_ns,
        elements,
        temperatures,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use geomag_messages::time::parse_iso;

    #[test]
    fn tt2000_counts_the_leap_seconds() {
        // The epoch: 2000-01-01T11:58:55.816 UTC.
        assert_eq!(
            tt2000(parse_iso("2000-01-01T11:58:55.816Z").unwrap()),
            Ok(0)
        );
        // 2017 on: 37 s of TAI − UTC and 32.184 s of TT − TAI.
        let t = parse_iso("2020-01-01T00:00:00Z").unwrap();
        assert_eq!(tt2000(t).unwrap(), t - J2000_NOON_UNIX_NS + 69_184_000_000);
        for t in [
            "1972-01-01T00:00:00Z",
            "2016-12-31T23:59:59Z",
            "2017-01-01T00:00:00Z",
        ] {
            let t = parse_iso(t).unwrap();
            assert_eq!(from_tt2000(tt2000(t).unwrap()), t);
        }
        assert!(tt2000(parse_iso("1971-12-31T23:59:59Z").unwrap()).is_err());
    }

    #[test]
    fn a_file_reads_back_as_written() {
        let t0 = parse_iso("2020-01-01T00:00:00Z").unwrap();
        let file = ImagCdf {
            global: vec![
                ("IagaCode".into(), vec![Value::Text("BOU".into())]),
                ("Latitude".into(), vec![Value::Double(40.137)]),
                ("PublicationDate".into(), vec![Value::Time(t0)]),
                (
                    "Comments".into(),
                    vec![Value::Text("one".into()), Value::Text("two".into())],
                ),
            ],
            times_ns: (0..3).map(|k| t0 + k * NANOS_PER_SECOND).collect(),
            elements: vec![
                Element {
                    code: "X".into(),
                    values: vec![1.5, f64::NAN, -2.25],
                    times_ns: None,
                },
                Element {
                    code: "S".into(),
                    values: vec![48000.0, 48000.5, 48001.0],
                    times_ns: None,
                },
            ],
            temperatures: Vec::new(),
        };
        let bytes = write(&file).unwrap();
        let back = read(&bytes).unwrap();
        assert_eq!(back.global, file.global);
        assert_eq!(back.times_ns, file.times_ns);
        assert_eq!(
            format!("{:?}", back.elements),
            format!("{:?}", file.elements)
        );
        assert!(read(&bytes[..100]).is_err());
        let mut compressed = bytes.clone();
        compressed[4..8].copy_from_slice(&0xCCCC_0001u32.to_be_bytes());
        assert!(read(&compressed)
            .unwrap_err()
            .message
            .contains("compressed"));
    }

    /// A day's file with a 5-s scalar and a 1-min temperature, each with its own times.
    fn separate_times() -> ImagCdf {
        let t0 = parse_iso("2020-06-01T00:00:00Z").unwrap();
        let n = 600;
        let grid = |step: i64, count: i64| -> Vec<i64> {
            (0..count)
                .map(|k| t0 + k * step * NANOS_PER_SECOND)
                .collect()
        };
        let vector = |k: usize| Element {
            code: ["X", "Y", "Z"][k].into(),
            values: (0..n).map(|i| (i * (k + 1)) as f64).collect(),
            times_ns: None,
        };
        ImagCdf {
            global: vec![("IagaCode".into(), vec![Value::Text("TST".into())])],
            times_ns: grid(1, n as i64),
            elements: vec![
                vector(0),
                vector(1),
                vector(2),
                Element {
                    code: "S".into(),
                    values: (0..n / 5).map(|i| 48000.0 + i as f64).collect(),
                    times_ns: Some(grid(5, (n / 5) as i64)),
                },
            ],
            temperatures: vec![Temperature {
                location: "sensor".into(),
                values: vec![
                    21.5,
                    f64::NAN,
                    22.0,
                    22.5,
                    23.0,
                    23.5,
                    24.0,
                    24.5,
                    25.0,
                    25.5,
                ],
                times_ns: Some(grid(60, 10)),
            }],
        }
    }

    #[test]
    fn a_scalar_and_a_temperature_keep_their_own_times() {
        let file = separate_times();
        let bytes = write(&file).unwrap();
        let back = read(&bytes).unwrap();
        assert_eq!(back.times_ns, file.times_ns);
        assert_eq!(
            format!("{:?}", back.elements),
            format!("{:?}", file.elements)
        );
        assert_eq!(
            format!("{:?}", back.temperatures),
            format!("{:?}", file.temperatures)
        );
        let names = String::from_utf8_lossy(&bytes);
        for name in [
            "GeomagneticVectorTimes",
            "GeomagneticScalarTimes",
            "Temperature1Times",
            "Celsius",
            "Temperature sensor",
        ] {
            assert!(names.contains(name), "{name}");
        }
        assert!(!names.contains("DataTimes"));
    }

    /// Every prefix and a bit flipped in every byte (every 7th bit position) of two files: an
    /// error or a read whose every variable matches its times, never a panic.
    #[test]
    fn truncated_and_bit_flipped_files_are_errors_or_valid_reads() {
        let mut small = separate_times();
        for e in &mut small.elements {
            let keep = if e.times_ns.is_some() { 4 } else { 20 };
            e.values.truncate(keep);
            if let Some(t) = &mut e.times_ns {
                t.truncate(keep);
            }
        }
        small.times_ns.truncate(20);
        small.temperatures[0].values.truncate(2);
        small.temperatures[0].times_ns.as_mut().unwrap().truncate(2);
        let bytes = write(&small).unwrap();
        let mut reads = 0;
        let mut errors = 0;
        let mut check = |b: &[u8]| match read(b) {
            Ok(f) => {
                reads += 1;
                for e in &f.elements {
                    assert_eq!(e.values.len(), f.times_of(e).len());
                }
                for t in &f.temperatures {
                    assert_eq!(
                        t.values.len(),
                        t.times_ns.as_ref().unwrap_or(&f.times_ns).len()
                    );
                }
            }
            Err(_) => errors += 1,
        };
        for end in 0..bytes.len() {
            check(&bytes[..end]);
        }
        for at in 0..bytes.len() {
            let mut flipped = bytes.clone();
            flipped[at] ^= 1 << (at % 8);
            check(&flipped);
            flipped[at] = 0xFF;
            check(&flipped);
        }
        assert!(errors > bytes.len(), "every truncation is an error");
        assert!(reads > 0, "a flip in a value still reads");
    }
}
