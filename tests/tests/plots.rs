//! `geomag plot` on the committed session and on an output directory; `demo` writes its plots.

use std::path::{Path, PathBuf};

fn repo(path: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(path)
}

fn shared(path: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../shared/data")
        .join(path)
}

fn geomag(args: &[&std::ffi::OsStr]) -> std::process::Output {
    let output = crate::util::geomag_command().args(args).output().unwrap();
    assert!(
        output.status.success(),
        "{args:?}: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    output
}

/// Decodes a PNG and checks it is a real picture: large, and with a good share of drawn
/// (non-white) pixels in several colours.
fn assert_readable_png(path: &Path) {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    assert!(
        bytes.starts_with(b"\x89PNG\r\n\x1a\n"),
        "{}: no PNG signature",
        path.display()
    );
    assert!(
        bytes.len() > 20_000,
        "{}: {} bytes",
        path.display(),
        bytes.len()
    );
    let decoder = png::Decoder::new(std::io::Cursor::new(&bytes));
    let mut reader = decoder.read_info().unwrap();
    let mut pixels = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut pixels).unwrap();
    assert!(
        info.width >= 1000 && info.height >= 800,
        "{}: {}×{}",
        path.display(),
        info.width,
        info.height
    );
    assert_eq!(info.color_type, png::ColorType::Rgb);
    let rgb: Vec<[u8; 3]> = pixels[..info.buffer_size()]
        .chunks(3)
        .map(|p| [p[0], p[1], p[2]])
        .collect();
    let drawn = rgb.iter().filter(|p| **p != [255, 255, 255]).count();
    let fraction = drawn as f64 / rgb.len() as f64;
    assert!(
        (0.01..0.6).contains(&fraction),
        "{}: {:.1} % of the pixels drawn",
        path.display(),
        100.0 * fraction
    );
    // Data are drawn in colour (axes and text are grey or black).
    let coloured = rgb
        .iter()
        .filter(|p| {
            let (lo, hi) = (p.iter().min().unwrap(), p.iter().max().unwrap());
            hi - lo > 80
        })
        .count();
    assert!(
        coloured > 500,
        "{}: only {coloured} coloured pixels",
        path.display()
    );
}

fn assert_svg(path: &Path, needles: &[&str]) {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    assert!(
        text.trim_start().starts_with("<svg") && text.trim_end().ends_with("</svg>"),
        "{}: not a whole SVG document",
        path.display()
    );
    for needle in needles {
        assert!(
            text.contains(needle),
            "{}: lacks {needle:?}",
            path.display()
        );
    }
}

#[test]
fn plot_draws_the_committed_session() {
    let out = tempfile::tempdir().unwrap();
    let output = geomag(&[
        "plot".as_ref(),
        repo("recordings/demo-1day.mcap").as_os_str(),
        "--out".as_ref(),
        out.path().as_os_str(),
    ]);
    let stdout = String::from_utf8_lossy(&output.stdout);
    for name in ["baselines", "regression", "coefficients"] {
        let png = out.path().join(format!("{name}.png"));
        assert!(stdout.contains(&png.display().to_string()), "{stdout}");
        assert_readable_png(&png);
    }
    // Axes carry units and UTC time; the figures say what they show.
    assert_svg(
        &out.path().join("baselines.svg"),
        &["UTC time", "X baseline (nT)", "before", "after", "seq 48"],
    );
    assert_svg(
        &out.path().join("regression.svg"),
        &["variometer V (nT)", "least squares", "nT/nT"],
    );
    assert_svg(
        &out.path().join("coefficients.svg"),
        &["m11", "x0 (nT)", "standard error", "offsets-only fit"],
    );
    // No reference, no Fig. 5; nothing else left in the directory.
    let mut names: Vec<String> = std::fs::read_dir(out.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert_eq!(
        names,
        [
            "baselines.png",
            "baselines.svg",
            "coefficients.png",
            "coefficients.svg",
            "regression.png",
            "regression.svg"
        ]
    );
}

#[test]
fn demo_writes_plots_and_plot_redraws_its_directory() {
    let out = tempfile::tempdir().unwrap();
    let demo = out.path().join("demo");
    geomag(&[
        "demo".as_ref(),
        "--days".as_ref(),
        "1".as_ref(),
        "--out".as_ref(),
        demo.as_os_str(),
    ]);
    for name in [
        "baselines",
        "regression",
        "coefficients",
        "corrected-minus-reference",
    ] {
        assert_readable_png(&demo.join("plots").join(format!("{name}.png")));
    }
    assert_svg(
        &demo.join("plots/corrected-minus-reference.svg"),
        &["corrected − reference", "RMS", "(nT)"],
    );
    // The directory alone (its session.mcap) draws the same figures.
    let again = out.path().join("again");
    geomag(&[
        "plot".as_ref(),
        demo.as_os_str(),
        "--out".as_ref(),
        again.as_os_str(),
    ]);
    assert_readable_png(&again.join("coefficients.png"));
}

#[test]
fn plot_draws_a_run_directory_without_a_recording() {
    let out = tempfile::tempdir().unwrap();
    let run = out.path().join("run");
    let data = shared("magpy/dou-autodif-2020-08-01");
    geomag(&[
        "run".as_ref(),
        "--variometer".as_ref(),
        data.join("variometer-implied-2020-08-01.csv").as_os_str(),
        "--absolutes".as_ref(),
        data.join("spots-2020-08-01.csv").as_os_str(),
        "--station".as_ref(),
        "DOU".as_ref(),
        "--out".as_ref(),
        run.as_os_str(),
    ]);
    std::fs::remove_dir_all(run.join("plots")).unwrap();
    let plots = out.path().join("plots");
    geomag(&[
        "plot".as_ref(),
        run.as_os_str(),
        "--out".as_ref(),
        plots.as_os_str(),
    ]);
    assert_readable_png(&plots.join("baselines.png"));
    assert_readable_png(&plots.join("regression.png"));
    // The 19:41 blunder is drawn as a rejected set.
    assert_svg(&plots.join("baselines.svg"), &["rejected", "DOU"]);
}

#[test]
fn plot_refuses_bad_input_clearly_and_writes_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let not_mcap = dir.path().join("notes.mcap");
    std::fs::write(&not_mcap, "not a recording\n").unwrap();
    let empty_dir = dir.path().join("empty");
    std::fs::create_dir(&empty_dir).unwrap();
    let bad_csv_dir = dir.path().join("bad");
    std::fs::create_dir(&bad_csv_dir).unwrap();
    std::fs::write(
        bad_csv_dir.join("calibration.json"),
        r#"{"station": "DOU", "sensor": "v", "matrix": [[1,0,0],[0,1,0],[0,0,1]], "offset": [0,0,0]}"#,
    )
    .unwrap();
    std::fs::write(
        bad_csv_dir.join("baselines.csv"),
        "time,status,before_x,before_y,before_z,after_x,after_y,after_z\n2020-08-01T00:11:00Z,used,1,2,x,4,5,6\n",
    )
    .unwrap();
    let cases: [(&Path, &str); 4] = [
        (&not_mcap, "not an MCAP file"),
        (&empty_dir, "not an output directory"),
        (
            &bad_csv_dir,
            "baselines.csv:2: field before_z: not a number",
        ),
        (
            Path::new("/nonexistent/session.mcap"),
            "no such file or directory",
        ),
    ];
    for (input, needle) in cases {
        let out = dir.path().join("out");
        let output = crate::util::geomag_command()
            .args([
                "plot".as_ref(),
                input.as_os_str(),
                "--out".as_ref(),
                out.as_os_str(),
            ])
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert_eq!(output.status.code(), Some(1), "{input:?}: {stderr}");
        assert!(stderr.contains(needle), "{input:?}: {stderr}");
        assert!(!stderr.contains("panicked"), "{stderr}");
        let left = std::fs::read_dir(&out).map_or(0, |d| d.count());
        assert_eq!(left, 0, "{input:?}: files left in {}", out.display());
    }
}
