//! The writer: 70-column lines, the header's keys in order, data lines formatted without
//! allocation.

use geomag_messages::time::{self, Civil};
use std::fmt::Write as _;

/// What the writer needs besides the rows.
#[derive(Debug, Clone, PartialEq)]
pub struct IagaHeader {
    /// Header `(label, value)` pairs, written in this order (mandatory keys first).
    pub fields: Vec<(String, String)>,
    /// Comment lines.
    pub comments: Vec<String>,
    /// Station code (three letters or more).
    pub station: String,
    /// The four element names.
    pub elements: [String; 4],
}

impl IagaHeader {
    /// The same header with `Publication Date YYYY-MM-DD` (the optional 13th header line of
    /// the manual, after `Data Type`), replacing one already there.
    pub fn with_publication_date(&self, t_ns: i64) -> IagaHeader {
        let c = Civil::from_nanos(t_ns);
        let date = format!("{:04}-{:02}-{:02}", c.year, c.month, c.day);
        let mut header = self.clone();
        header
            .fields
            .retain(|(k, _)| !k.eq_ignore_ascii_case("Publication Date"));
        let at = header
            .fields
            .iter()
            .position(|(k, _)| k.eq_ignore_ascii_case("Data Type"))
            .map_or(header.fields.len(), |k| k + 1);
        header
            .fields
            .insert(at, ("Publication Date".to_string(), date));
        header
    }
}

/// Writes one header line: label from column 2, value from column 25, `|` in column 70.
fn header_line(out: &mut String, label: &str, value: &str) {
    let _ = write!(out, " {label:<22} {value:<45.45}|");
    out.push('\n');
}

/// Writes a whole file with LF line ends. `fills[c]` is written for NaN in column c
/// (99999.00 for missing, 88888.00 for not recorded).
pub fn write(
    header: &IagaHeader,
    times_ns: &[i64],
    values: &[[f64; 4]],
    fills: [f64; 4],
) -> String {
    let mut out = String::with_capacity(80 * (times_ns.len() + 30));
    for (label, value) in &header.fields {
        header_line(&mut out, label, value);
    }
    for comment in &header.comments {
        let _ = write!(out, " # {comment:<66.66}|");
        out.push('\n');
    }
    let mut columns = String::from("DATE       TIME         DOY     ");
    for (i, e) in header.elements.iter().enumerate() {
        let label = format!("{}{}", header.station, e);
        if i < 3 {
            let _ = write!(columns, "{label:<10}");
        } else {
            let _ = write!(columns, "{label:<7}|");
        }
    }
    out.push_str(&columns);
    out.push('\n');
    for (t_ns, row) in times_ns.iter().zip(values) {
        write_data_line(&mut out, *t_ns, row, &fills);
    }
    out
}

/// Room for one value written by the fast path: at most 17 bytes (sign, 13 integer digits as
/// |v|·100 may round up to 10¹⁴, point, 2 decimals).
pub(super) const VALUE_FIELD: usize = 20;

/// Bytes of a data line when every field takes the fast path: 30 for the date, time and day
/// of year, one field per value, the line end.
const LINE_BUFFER: usize = 30 + 4 * VALUE_FIELD + 1;

/// Appends one data line.
///
/// The digits are written straight into a stack buffer, which is appended once: the `fmt`
/// machinery (`{:04}`, `{:10.2}`) took most of the time of writing a 1 Hz day. The output is
/// byte for byte what `write!` with those formats gives; a year outside 0–9999 and a value the
/// fast path cannot round with certainty (see [`value_10_2`]) go through `write!` itself.
pub fn write_data_line(out: &mut String, t_ns: i64, row: &[f64; 4], fills: &[f64; 4]) {
    let mut line = [b' '; LINE_BUFFER];
    let mut len = 0;
    let c = Civil::from_nanos(t_ns);
    // Always so for i64 nanoseconds (1677 to 2262); `{:04}` pads a shorter year and writes a
    // negative one as `-001`, which the fast path does not attempt.
    if (0..=9999).contains(&c.year) {
        date_time(&mut line, &c);
        len = 30;
    } else {
        let _ = write!(
            out,
            "{:04}-{:02}-{:02} {:02}:{:02}:{:02}.{:03} {:03}   ",
            c.year,
            c.month,
            c.day,
            c.hour,
            c.minute,
            c.second,
            c.nanos / 1_000_000,
            time::day_of_year(c.year, c.month, c.day)
        );
    }
    for (v, fill) in row.iter().zip(fills) {
        let v = if v.is_finite() { *v } else { *fill };
        let field: &mut [u8; VALUE_FIELD] = (&mut line[len..len + VALUE_FIELD])
            .try_into()
            .expect("a whole field");
        match value_10_2(field, v) {
            Some(n) => len += n,
            None => {
                out.push_str(ascii(&line[..len]));
                len = 0;
                let _ = write!(out, "{v:10.2}");
            }
        }
    }
    line[len] = b'\n';
    out.push_str(ascii(&line[..=len]));
}

/// The bytes written by the fast paths, which are ASCII.
pub(super) fn ascii(bytes: &[u8]) -> &str {
    std::str::from_utf8(bytes).expect("data line bytes are ASCII")
}

/// Writes `YYYY-MM-DD hh:mm:ss.sss DDD   ` (30 bytes, a year in 0–9999) into `line[..30]`,
/// as `{:04}-{:02}-{:02} {:02}:{:02}:{:02}.{:03} {:03}   ` does.
fn date_time(line: &mut [u8; LINE_BUFFER], c: &Civil) {
    fn digits<const N: usize>(slot: &mut [u8], mut value: u32) {
        for byte in slot[..N].iter_mut().rev() {
            *byte = b'0' + (value % 10) as u8;
            value /= 10;
        }
    }
    let year = c.year as u32;
    digits::<4>(&mut line[0..], year);
    line[4] = b'-';
    digits::<2>(&mut line[5..], c.month);
    line[7] = b'-';
    digits::<2>(&mut line[8..], c.day);
    line[10] = b' ';
    digits::<2>(&mut line[11..], c.hour);
    line[13] = b':';
    digits::<2>(&mut line[14..], c.minute);
    line[16] = b':';
    digits::<2>(&mut line[17..], c.second);
    line[19] = b'.';
    digits::<3>(&mut line[20..], c.nanos / 1_000_000);
    line[23] = b' ';
    digits::<3>(&mut line[24..], day_of_year(c));
    line[27..30].fill(b' ');
}

/// Day of the year of a broken-down time, equal to [`time::day_of_year`] without its two
/// calls of `days_from_civil`.
pub(super) fn day_of_year(c: &Civil) -> u32 {
    const BEFORE_MONTH: [u32; 12] = [0, 31, 59, 90, 120, 151, 181, 212, 243, 273, 304, 334];
    let leap_day = u32::from(c.month > 2 && time::is_leap_year(c.year));
    BEFORE_MONTH[(c.month - 1) as usize] + c.day + leap_day
}

/// Writes `v` as `{:10.2}` would into `field`, returning the number of bytes, when that can be
/// done without the exact decimal expansion of `v`; `None` otherwise (nothing to use).
///
/// `{:.2}` rounds the exact binary value of `v` to two decimals (ties to even, which only
/// odd multiples of 1/8 reach), prints a minus sign for every negative value, -0.0 and values
/// rounding to zero included, and `{:10}` pads with spaces on the left to 10 bytes, never
/// truncating. Here `s = |v| · 100` is rounded by the multiplication by at most half an ulp,
/// less than `s · 2⁻⁵³` (for a subnormal `s`, less than 2⁻¹⁰⁷⁴, far below a half). When the fraction of `s` is further than `s · 10⁻¹⁵` from ½, the
/// exact product lies on the same side of the same half-integer, so both round to the same
/// integer `n`, and `n` printed with a point before its last two digits is the exact answer.
/// Values with `|v| ≥ 10¹²`, non-finite values and near-ties take `None`.
pub(super) fn value_10_2(field: &mut [u8; VALUE_FIELD], v: f64) -> Option<usize> {
    let a = v.abs();
    // Infinity is not below the bound either.
    if a.is_nan() || a >= 1e12 {
        return None;
    }
    let s = a * 100.0;
    // s < 10¹⁴ < 2⁶³: the conversion truncates, i.e. takes the floor; `s - whole` is exact.
    let whole = s as u64;
    let fraction = s - whole as f64;
    if (fraction - 0.5).abs() <= s * 1e-15 {
        return None;
    }
    let n = whole + u64::from(fraction > 0.5);
    // Bytes of the text: the integer part (at least one digit), the point, two decimals, the
    // sign; at most 13 + 3 + 1 = 17 as n ≤ 10¹⁴.
    let mut integer_digits = 1;
    let mut rest = n / 100;
    while rest >= 10 {
        integer_digits += 1;
        rest /= 10;
    }
    let negative = v.is_sign_negative();
    let width = (integer_digits + 3 + usize::from(negative)).max(10);
    // Spaces on the left, then the text right-aligned in `width`, written from the right.
    field.fill(b' ');
    let mut n = n;
    let mut at = width;
    for _ in 0..2 {
        at -= 1;
        field[at] = b'0' + (n % 10) as u8;
        n /= 10;
    }
    at -= 1;
    field[at] = b'.';
    for _ in 0..integer_digits {
        at -= 1;
        field[at] = b'0' + (n % 10) as u8;
        n /= 10;
    }
    if negative {
        field[at - 1] = b'-';
    }
    Some(width)
}
