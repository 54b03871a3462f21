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
    /// CDF_INT4.
    Int(i32),
}

/// A data variable: `GeomagneticField<E>` and its values (NaN for missing).
#[derive(Debug, Clone, PartialEq)]
pub struct Element {
    /// The element code (`X`, `H`, `D`, `F`, `G`, …).
    pub code: String,
    /// One value per time (nT, or degrees for D and I).
    pub values: Vec<f64>,
}

/// An ImagCDF file's contents.
#[derive(Debug, Clone, PartialEq)]
pub struct ImagCdf {
    /// Global attributes in order, each with its entries.
    pub global: Vec<(String, Vec<Value>)>,
    /// The sample times (Unix ns): the `DataTimes` variable.
    pub times_ns: Vec<i64>,
    /// The data variables, in order.
    pub elements: Vec<Element>,
}

impl ImagCdf {
    /// The first entry of a global attribute.
    pub fn attribute(&self, name: &str) -> Option<&Value> {
        self.global
            .iter()
            .find(|(n, _)| n == name)
            .and_then(|(_, v)| v.first())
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
    if let Some(e) = file
        .elements
        .iter()
        .find(|e| e.values.len() != file.times_ns.len())
    {
        return Err(err(format!(
            "element {}: {} values for {} times",
            e.code,
            e.values.len(),
            file.times_ns.len()
        )));
    }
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
    be32(&mut out, 1 + file.elements.len() as i32); // NzVars
    be64(&mut out, 0); // UIRhead
    be32(&mut out, 0);
    be32(&mut out, LEAP_SECONDS_UPDATED);
    be32(&mut out, -1);
    // Attributes: global, then variable ones (entries per data variable, numbered 1..).
    let mut previous_adr: Option<usize> = None;
    let per_variable = |name: &str, e: &Element| -> Value {
        match name {
            "DEPEND_0" => Value::Text("DataTimes".into()),
            "DISPLAY_TYPE" => Value::Text("time_series".into()),
            "LABLAXIS" => Value::Text(e.code.clone()),
            "FILLVAL" => Value::Double(FILL),
            "VALIDMIN" => Value::Double(-88880.0),
            "VALIDMAX" => Value::Double(88880.0),
            "FIELDNAM" => Value::Text(format!("Geomagnetic Field Element {}", e.code)),
            _ => Value::Text(units(&e.code).into()),
        }
    };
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
        .chain(variable_attributes.iter().map(|n| {
            let entries = file
                .elements
                .iter()
                .enumerate()
                .map(|(k, e)| (k as i32 + 1, per_variable(n, e)))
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
    // zVariables: DataTimes, then the elements.
    let times: Vec<u8> = file
        .times_ns
        .iter()
        .map(|t| tt2000(*t).map(|v| v.to_le_bytes()))
        .collect::<Result<Vec<_>, _>>()
        .map_err(err)?
        .concat();
    let mut variables: Vec<(String, i32, Vec<u8>)> = vec![("DataTimes".into(), CDF_TT2000, times)];
    for e in &file.elements {
        let bytes: Vec<u8> = e
            .values
            .iter()
            .flat_map(|v| (if v.is_finite() { *v } else { FILL }).to_le_bytes())
            .collect();
        variables.push((format!("GeomagneticField{}", e.code), CDF_DOUBLE, bytes));
    }
    let records = file.times_ns.len() as i32;
    let mut previous_vdr: Option<usize> = None;
    for (number, (name, data_type, bytes)) in variables.iter().enumerate() {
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
        be64(&mut out, vxr as i64);
        be64(&mut out, vxr as i64);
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

/// A big-endian field of a record (`None` past the end of the file).
fn be_i32(bytes: &[u8], at: usize) -> Option<i32> {
    Some(i32::from_be_bytes(bytes.get(at..at + 4)?.try_into().ok()?))
}

fn be_i64(bytes: &[u8], at: usize) -> Option<i64> {
    Some(i64::from_be_bytes(bytes.get(at..at + 8)?.try_into().ok()?))
}

fn gunzip(data: &[u8], what: &str) -> Result<Vec<u8>, FormatError> {
    use std::io::Read;
    let mut out = Vec::new();
    flate2::read::GzDecoder::new(data)
        .read_to_end(&mut out)
        .map_err(|e| FormatError::at(0, None, format!("{what}: GZIP: {e}")))?;
    Ok(out)
}

/// A whole-file compressed CDF (CCR after the magic numbers) as the uncompressed file.
fn uncompressed_file(bytes: &[u8]) -> Result<Vec<u8>, FormatError> {
    let ends = || FormatError::at(0, None, "the compressed file ends early");
    let size = usize::try_from(be_i64(bytes, 8).ok_or_else(ends)?).map_err(|_| ends())?;
    if be_i32(bytes, 16) != Some(10) {
        return Err(FormatError::at(0, None, "a compressed CDF without its CCR"));
    }
    let cpr = usize::try_from(be_i64(bytes, 20).ok_or_else(ends)?).map_err(|_| ends())?;
    let method = be_i32(bytes, cpr + 12).ok_or_else(ends)?;
    if method != 5 {
        return Err(FormatError::at(
            0,
            None,
            format!("CDF compression {method}: only GZIP (5) is read"),
        ));
    }
    let data = bytes.get(8 + 32..8 + size).ok_or_else(ends)?;
    let mut file = Vec::with_capacity(data.len() * 4);
    file.extend_from_slice(&0xCDF3_0001u32.to_be_bytes());
    file.extend_from_slice(&0x0000_FFFFu32.to_be_bytes());
    file.extend(gunzip(data, "the compressed file")?);
    Ok(file)
}

/// Appends the values the VXR chain at `vxr` points to: VVRs as they are, CVVRs inflated,
/// nested VXRs followed.
fn values_of(bytes: &[u8], mut vxr: i64, name: &str, out: &mut Vec<u8>) -> Result<(), FormatError> {
    let ends = || FormatError::at(0, None, format!("{name}: its values end early"));
    let at = |v: i64| {
        usize::try_from(v)
            .ok()
            .filter(|v| *v < bytes.len())
            .ok_or_else(ends)
    };
    let mut guard = 0;
    while vxr != 0 {
        guard += 1;
        if guard > 1_000_000 {
            return Err(FormatError::at(
                0,
                None,
                format!("{name}: a VXR chain loops"),
            ));
        }
        let x = at(vxr)?;
        let n = be_i32(bytes, x + 20).ok_or_else(ends)?.max(0) as usize;
        let used = be_i32(bytes, x + 24).ok_or_else(ends)?.max(0) as usize;
        for k in 0..used.min(n) {
            let first = be_i32(bytes, x + 28 + 4 * k).ok_or_else(ends)?.max(0) as usize;
            let last = be_i32(bytes, x + 28 + 4 * n + 4 * k)
                .ok_or_else(ends)?
                .max(0) as usize;
            let record = at(be_i64(bytes, x + 28 + 8 * n + 8 * k).ok_or_else(ends)?)?;
            let count = (last + 1).saturating_sub(first);
            match be_i32(bytes, record + 8).ok_or_else(ends)? {
                7 => out.extend_from_slice(
                    bytes
                        .get(record + 12..record + 12 + 8 * count)
                        .ok_or_else(ends)?,
                ),
                13 => {
                    let size = usize::try_from(be_i64(bytes, record + 16).ok_or_else(ends)?)
                        .map_err(|_| ends())?;
                    let data = bytes
                        .get(record + 24..record + 24 + size)
                        .ok_or_else(ends)?;
                    let block = gunzip(data, name)?;
                    out.extend_from_slice(block.get(..8 * count).ok_or_else(ends)?);
                }
                6 => values_of(bytes, record as i64, name, out)?,
                other => {
                    return Err(FormatError::at(
                        0,
                        None,
                        format!("{name}: a value record of type {other}"),
                    ))
                }
            }
        }
        vxr = be_i64(bytes, x + 12).ok_or_else(ends)?;
    }
    Ok(())
}

/// Reads a CDF version 3 file with little-endian values (what [`write`] writes, and what the
/// CDF library writes, uncompressed or GZIP-compressed): the global attributes, `DataTimes`
/// and the `GeomagneticField<E>` variables.
///
/// # Errors
/// Not a CDF, a big-endian CDF, another compression than GZIP, or a record that does not
/// parse, with the offset.
pub fn read(bytes: &[u8]) -> Result<ImagCdf, FormatError> {
    let err = |m: String| FormatError::at(0, None, m);
    let early = |at: usize| err(format!("offset {at}: the file ends early"));
    let i32_at = |at: usize| be_i32(bytes, at).ok_or_else(|| early(at));
    let i64_at = |at: usize| be_i64(bytes, at).ok_or_else(|| early(at));
    let offset = |v: i64| -> Result<usize, FormatError> {
        usize::try_from(v)
            .ok()
            .filter(|v| *v < bytes.len())
            .ok_or_else(|| err(format!("a record offset {v} outside the file")))
    };
    if bytes.len() < 8 || bytes[..4] != 0xCDF3_0001u32.to_be_bytes() {
        return Err(err("not a CDF version 3 file".into()));
    }
    if bytes[4..8] == 0xCCCC_0001u32.to_be_bytes() {
        return read(&uncompressed_file(bytes)?);
    }
    if bytes[4..8] != 0x0000_FFFFu32.to_be_bytes() {
        return Err(err(
            "not a CDF version 3 file (unknown second magic number)".into(),
        ));
    }
    let encoding = i32_at(8 + 12 + 8 + 8)?;
    if encoding != IBMPC && encoding != 2 && encoding != 9 {
        return Err(err(format!(
            "CDF encoding {encoding}: only little-endian values are read"
        )));
    }
    let gdr = offset(i64_at(8 + 12)?)?;
    let z_head = i64_at(gdr + 20)?;
    let adr_head = i64_at(gdr + 28)?;
    let text = |b: &[u8]| {
        String::from_utf8_lossy(b)
            .trim_end_matches('\0')
            .to_string()
    };
    let value = |data_type: i32, elems: usize, at: usize| -> Result<Vec<Value>, FormatError> {
        let slice = |n: usize| {
            bytes
                .get(at..at + n)
                .ok_or_else(|| err(format!("offset {at}: the file ends early")))
        };
        Ok(match data_type {
            CDF_CHAR | 52 => vec![Value::Text(text(slice(elems)?))],
            CDF_DOUBLE | 22 => slice(8 * elems)?
                .chunks(8)
                .map(|c| Value::Double(f64::from_le_bytes(c.try_into().expect("8 bytes"))))
                .collect(),
            CDF_TT2000 => slice(8 * elems)?
                .chunks(8)
                .map(|c| Value::Time(from_tt2000(i64::from_le_bytes(c.try_into().expect("8")))))
                .collect(),
            CDF_INT4 => slice(4 * elems)?
                .chunks(4)
                .map(|c| Value::Int(i32::from_le_bytes(c.try_into().expect("4 bytes"))))
                .collect(),
            other => return Err(err(format!("attribute data type {other} not read"))),
        })
    };
    let mut global = Vec::new();
    let mut next = adr_head;
    while next != 0 {
        let adr = offset(next)?;
        let scope = i32_at(adr + 28)?;
        let name = text(bytes.get(adr + 68..adr + 324).unwrap_or_default());
        if scope == 1 || scope == 3 {
            let mut entries = Vec::new();
            let mut entry = i64_at(adr + 20)?;
            while entry != 0 {
                let e = offset(entry)?;
                let data_type = i32_at(e + 24)?;
                let elems = i32_at(e + 32)?.max(0) as usize;
                entries.extend(value(data_type, elems, e + 56)?);
                entry = i64_at(e + 12)?;
            }
            global.push((name, entries));
        }
        next = i64_at(adr + 12)?;
    }
    let mut times_ns = Vec::new();
    let mut elements = Vec::new();
    let mut next = z_head;
    while next != 0 {
        let vdr = offset(next)?;
        let data_type = i32_at(vdr + 20)?;
        let records = (i32_at(vdr + 24)? + 1).max(0) as usize;
        let name = text(bytes.get(vdr + 84..vdr + 340).unwrap_or_default());
        // The values, from every VXR entry (VVR, GZIP-compressed CVVR, or a nested VXR).
        let mut raw = Vec::with_capacity(records * 8);
        values_of(bytes, i64_at(vdr + 28)?, &name, &mut raw)?;
        let values: Vec<[u8; 8]> = raw
            .chunks(8)
            .take(records)
            .map(|c| c.try_into().expect("8 bytes"))
            .collect();
        if name == "DataTimes" || name == "GeomagneticVectorTimes" {
            if data_type != CDF_TT2000 {
                return Err(err(format!(
                    "{name}: data type {data_type}, not CDF_TT2000"
                )));
            }
            times_ns = values
                .iter()
                .map(|b| from_tt2000(i64::from_le_bytes(*b)))
                .collect();
        } else if let Some(code) = name.strip_prefix("GeomagneticField") {
            if data_type != CDF_DOUBLE && data_type != 22 {
                return Err(err(format!(
                    "{name}: data type {data_type}, not CDF_DOUBLE"
                )));
            }
            elements.push(Element {
                code: code.to_string(),
                values: values
                    .iter()
                    .map(|b| {
                        let v = f64::from_le_bytes(*b);
                        if v.is_nan() || v >= FILL {
                            f64::NAN
                        } else {
                            v
                        }
                    })
                    .collect(),
            });
        }
        next = i64_at(vdr + 12)?;
    }
    Ok(ImagCdf {
        global,
        times_ns,
        elements,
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
                },
                Element {
                    code: "F".into(),
                    values: vec![48000.0, 48000.5, 48001.0],
                },
            ],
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
}
