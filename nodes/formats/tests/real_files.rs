//! The readers on the shared real files, and the writer reproducing their data lines.

use geomag_formats::csv::{read_spots, read_variometer, write_spots, write_variometer};
use geomag_formats::iaga2002::{
    self, IagaFile, IagaHeader, VectorFrame, MANDATORY_KEYS, MISSING, NOT_RECORDED,
};

fn shared(path: &str) -> String {
    let path = format!("{}/../../../shared/data/{path}", env!("CARGO_MANIFEST_DIR"));
    std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path}: {e}"))
}

const IAGA_FILES: [&str; 5] = [
    "usgs/bou20141101vmin.min",
    "usgs/bou20141102vmin.min",
    "usgs/BOU20200101vsec.sec",
    "usgs/BOU202005vmin.min",
    "magpy/example5.sec",
];

#[test]
fn every_shared_iaga_file_reads_and_writes_back_its_data_lines() {
    for name in IAGA_FILES {
        let text = shared(name);
        let file = IagaFile::parse(&text).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert!(file.times_ns.len() >= 61, "{name}");
        let header = file.header.clone();
        let written = iaga2002::write(&header, &file.times_ns, &file.values, [MISSING; 4]);
        let data = |t: &str| -> Vec<String> {
            t.lines()
                .map(|l| l.trim_end_matches('\r').to_string())
                .filter(|l| l.as_bytes().first().is_some_and(u8::is_ascii_digit))
                .collect()
        };
        assert_eq!(data(&written), data(&text), "{name}: data lines differ");
        // The header of what we wrote: 70 columns, `|` last, every mandatory key at column 2.
        for line in written
            .lines()
            .take_while(|l| !l.starts_with(|c: char| c.is_ascii_digit()))
        {
            assert_eq!(line.len(), 70, "{name}: {line:?}");
            assert!(line.ends_with('|'), "{name}: {line:?}");
        }
        for key in MANDATORY_KEYS {
            let found = written
                .lines()
                .any(|l| l.len() > 24 && l[1..24].trim().eq_ignore_ascii_case(key));
            assert!(found, "{name}: mandatory key {key} missing");
        }
        let again = IagaFile::parse(&written).unwrap();
        assert_eq!(again.times_ns, file.times_ns);
    }
}

#[test]
fn elements_map_to_uvw_as_documented() {
    let hdz = IagaFile::parse(&shared("usgs/bou20141101vmin.min")).unwrap();
    let (samples, frame) = hdz.to_variometer_samples();
    assert_eq!(frame, VectorFrame::HdzToCartesian);
    let (h, d) = (hdz.values[0][0], (hdz.values[0][1] / 60.0).to_radians());
    assert!(
        (samples[0].uvw[0] - h * d.cos()).abs() < 1e-9
            && (samples[0].uvw[1] - h * d.sin()).abs() < 1e-9
    );
    assert_eq!(samples[0].f, hdz.values[0][3]);

    let ehz = IagaFile::parse(&shared("magpy/example5.sec")).unwrap();
    let (samples, frame) = ehz.to_variometer_samples();
    assert_eq!(frame, VectorFrame::SwapFirstTwo);
    assert_eq!(samples[0].uvw, [21027.32, 16.56, 43859.29]);
    assert_eq!(samples.len(), 86_400);

    let hez = IagaFile::parse(&shared("usgs/BOU20200101vsec.sec")).unwrap();
    assert_eq!(hez.to_variometer_samples().1, VectorFrame::AsIs);
    assert_eq!(hez.interval_ns(), Some(1_000_000_000));

    let nul = IagaFile::parse(&shared("usgs/BOU202005vmin.min")).unwrap();
    assert_eq!(
        nul.header.elements,
        ["H", "E", "NUL", "NUL"].map(String::from)
    );
    let (samples, frame) = nul.to_variometer_samples();
    assert_eq!(frame, VectorFrame::Unknown);
    assert!(samples[0].uvw[2].is_nan() && samples[0].f.is_nan());
}

#[test]
fn fill_values_read_as_missing_and_write_back() {
    let text = shared("usgs/BOU20200101vsec.sec");
    let fixture: String = text
        .lines()
        .map(|l| {
            if l.starts_with("2020-01-01 00:00:05") {
                format!("{}  88888.00", &l[..60])
            } else {
                l.to_string()
            }
        })
        .collect::<Vec<_>>()
        .join("\n");
    let file = IagaFile::parse(&fixture).unwrap();
    assert!(file.values[5][3].is_nan());
    let header = IagaHeader {
        comments: vec![],
        ..file.header.clone()
    };
    let out = iaga2002::write(
        &header,
        &file.times_ns[5..6],
        &file.values[5..6],
        [MISSING, MISSING, MISSING, NOT_RECORDED],
    );
    assert!(out.lines().last().unwrap().ends_with("  88888.00"));
}

#[test]
fn malformed_iaga_files_name_line_and_field() {
    let text = shared("usgs/BOU20200101vsec.sec");
    let lines: Vec<&str> = text.lines().collect();
    let data_start = lines.iter().position(|l| l.starts_with("2020")).unwrap();
    let mutate = |index: usize, replacement: &str| {
        let mut l: Vec<String> = lines.iter().map(|s| s.to_string()).collect();
        l[index] = replacement.to_string();
        l.join("\n")
    };
    // A row back in time is dropped and listed; a strict reading refuses it at its line.
    let stepped_back = IagaFile::parse(&mutate(data_start + 3, lines[data_start + 1])).unwrap();
    let skipped = &stepped_back.skipped;
    assert_eq!(skipped.len(), 1, "{skipped:?}");
    let err = skipped[0].to_error("TIME");
    assert_eq!(
        (err.line, err.field.as_deref()),
        (data_start + 4, Some("TIME"))
    );
    assert!(err.message.contains("does not increase"), "{err}");
    let cases = [
        (
            mutate(
                data_start + 2,
                &lines[data_start + 2].replace("46874.61", "4687x.61"),
            ),
            data_start + 3,
            "value 3",
        ),
        (
            mutate(
                data_start + 2,
                &lines[data_start + 2].replace(" 001 ", " 002 "),
            ),
            data_start + 3,
            "DOY",
        ),
        (mutate(3, "not a header"), 4, "header"),
    ];
    for (text, line, field) in cases {
        let err = IagaFile::parse(&text).unwrap_err();
        assert_eq!(
            (err.line, err.field.as_deref()),
            (line, Some(field)),
            "{err}"
        );
    }
    assert!(IagaFile::parse("time,u,v,w\n").is_err());
    let err = IagaFile::parse(&text.replace("IAGA-2002", "IAGA-2000")).unwrap_err();
    assert_eq!(err.field.as_deref(), Some("Format"));
}

#[test]
fn reads_the_dourbes_pair() {
    let spots = read_spots(
        &shared("magpy/dou-autodif-2020-08-01/spots-2020-08-01.csv"),
        "DOU",
        "autodif",
    )
    .unwrap();
    assert_eq!(spots.records.len(), 48);
    assert!(
        spots.notes.iter().any(|n| n.contains("var_x")),
        "{:?}",
        spots.notes
    );
    assert!(!spots.records[0].d_deg.is_nan());
    let vario = read_variometer(&shared(
        "magpy/dou-autodif-2020-08-01/variometer-implied-2020-08-01.csv",
    ))
    .unwrap();
    assert_eq!(vario.records.len(), 96);
    assert_eq!(vario.records[0].uvw, [100.0, 252.535, 173.31]);
}

#[test]
fn csv_writers_round_trip_through_the_readers() {
    let spots = read_spots(
        &shared("magpy/dou-autodif-2020-08-01/spots-2020-08-01.csv"),
        "DOU",
        "autodif",
    )
    .unwrap()
    .records;
    let again = read_spots(&write_spots(&spots), "DOU", "autodif")
        .unwrap()
        .records;
    assert_eq!(
        again.iter().map(|s| (s.t_ns, s.xyz)).collect::<Vec<_>>(),
        spots.iter().map(|s| (s.t_ns, s.xyz)).collect::<Vec<_>>()
    );
    let vario = read_variometer(&shared(
        "magpy/dou-autodif-2020-08-01/variometer-implied-2020-08-01.csv",
    ))
    .unwrap()
    .records;
    let again = read_variometer(&write_variometer(&vario)).unwrap().records;
    assert_eq!(
        again.iter().map(|s| (s.t_ns, s.uvw)).collect::<Vec<_>>(),
        vario.iter().map(|s| (s.t_ns, s.uvw)).collect::<Vec<_>>()
    );
}

#[test]
fn bad_csv_input_names_line_and_field() {
    let err = read_spots("# c\ntime,x,y\n2020-01-01T00:00:00Z,1,2\n", "S", "i").unwrap_err();
    assert_eq!((err.line, err.field.as_deref()), (2, Some("x,y,z")));
    let repeated = read_spots(
        "time,x,y,z\n2020-01-01T00:00:00Z,20000,2,44000\n2020-01-01T00:00:00Z,20000,2,44000\n",
        "S",
        "i",
    )
    .unwrap();
    assert_eq!(repeated.records.len(), 1);
    let err = repeated.skipped[0].to_error("time");
    assert_eq!((err.line, err.field.as_deref()), (3, Some("time")));
    let err = read_spots("time,x,y,z\n2020-01-01T00:00:00Z,1,2,abc\n", "S", "i").unwrap_err();
    assert_eq!((err.line, err.field.as_deref()), (2, Some("z")));
    let err = read_variometer("time,u,v\n").unwrap_err();
    assert_eq!(err.field.as_deref(), Some("w"));
    let err = read_variometer("time,u,v,w\n2020-01-01T00:00:00Z,1,2\n").unwrap_err();
    assert_eq!(err.line, 2);
    let err = read_variometer("time,u,v,w\nyesterday,1,2,3\n").unwrap_err();
    assert_eq!((err.line, err.field.as_deref()), (2, Some("time")));
    let ok = read_variometer(
        "time,u,v,w\n2020-01-01T00:00:00,1,,99999\n# late comment\n2020-01-01T00:00:01Z,NaN,2,3\n",
    )
    .unwrap();
    assert!(
        ok.records[0].uvw[1].is_nan()
            && ok.records[0].uvw[2].is_nan()
            && ok.records[1].uvw[0].is_nan()
    );
    let dif = read_spots("time,d,i,f\n2020-01-01T00:00:00Z,0,90,48000\n", "S", "i").unwrap();
    assert!((dif.records[0].xyz[2] - 48000.0).abs() < 1e-9);
}

/// Every shared IAGA-2002 file written back with its own header, comments and elements is the
/// same file, line endings aside: header lines, comment lines, column header and data lines.
#[test]
fn every_shared_iaga_file_is_written_back_whole() {
    for name in IAGA_FILES {
        let text = shared(name);
        let file = IagaFile::parse(&text).unwrap_or_else(|e| panic!("{name}: {e}"));
        let header = file.header.clone();
        let written = iaga2002::write(&header, &file.times_ns, &file.values, [MISSING; 4]);
        let original: Vec<&str> = text.lines().map(|l| l.trim_end_matches('\r')).collect();
        let ours: Vec<&str> = written.lines().collect();
        assert_eq!(ours.len(), original.len(), "{name}: line count");
        for (i, (a, b)) in ours.iter().zip(&original).enumerate() {
            assert_eq!(a, b, "{name}:{}: line differs", i + 1);
        }
    }
}

/// The header of a file we write from scratch: every mandatory key, label in column 2, value
/// in column 25, `|` in column 70, 70 characters per header and column-header line.
#[test]
fn a_written_header_has_every_mandatory_key_at_its_columns() {
    let values = [
        "IAGA-2002",
        "geomag",
        "Dourbes",
        "DOU",
        "50.098",
        "4.595",
        "225",
        "XYZF",
        "UVW",
        "1 second",
        "1-second",
        "provisional",
    ];
    let header = IagaHeader {
        fields: MANDATORY_KEYS
            .iter()
            .zip(values)
            .map(|(k, v)| (k.to_string(), v.to_string()))
            .collect(),
        comments: vec!["a comment".to_string()],
        station: "DOU".to_string(),
        elements: ["X", "Y", "Z", "F"].map(String::from),
    };
    let t0 = 1_596_240_000_000_000_000; // 2020-08-01T00:00:00Z
    let text = iaga2002::write(
        &header,
        &[t0, t0 + 1_000_000_000],
        &[
            [20171.0, 586.0, 44394.0, f64::NAN],
            [f64::NAN, 586.5, 44394.25, 48765.0],
        ],
        [MISSING, MISSING, MISSING, NOT_RECORDED],
    );
    assert_eq!(iaga2002::sampling_text(1_000_000_000), "1 second");
    assert_eq!(iaga2002::sampling_text(10_000_000), "0.01 second");
    assert_eq!(iaga2002::interval_text(60_000_000_000), "1-minute");
    let lines: Vec<&str> = text.lines().collect();
    for (i, key) in MANDATORY_KEYS.iter().enumerate() {
        let line = lines[i];
        assert_eq!(line.len(), 70, "{line:?}");
        assert_eq!(&line[..1], " ", "{line:?}");
        assert_eq!(&line[1..1 + key.len()], *key, "{line:?}");
        assert!(line[1 + key.len()..24].trim().is_empty(), "{line:?}");
        assert_eq!(line[24..69].trim_end(), values[i], "{line:?}");
        assert_eq!(&line[69..], "|", "{line:?}");
    }
    assert_eq!(lines[12], format!(" # {:<66}|", "a comment"));
    assert_eq!(
        lines[13],
        "DATE       TIME         DOY     DOUX      DOUY      DOUZ      DOUF   |"
    );
    assert_eq!(
        lines[14],
        "2020-08-01 00:00:00.000 214     20171.00    586.00  44394.00  88888.00"
    );
    assert_eq!(
        lines[15],
        "2020-08-01 00:00:01.000 214     99999.00    586.50  44394.25  48765.00"
    );
    let back = IagaFile::parse(&text).unwrap();
    for (key, value) in MANDATORY_KEYS.iter().zip(values) {
        assert_eq!(back.header_value(key), Some(value), "{key}");
    }
}
