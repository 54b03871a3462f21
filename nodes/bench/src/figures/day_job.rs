//! The day job: `geomag correct` and the IAGA-2002 parse as whole processes, beside numpy.

use super::*;

fn correct_inputs(dir: &Path) -> Result<(PathBuf, PathBuf)> {
    let day = crate::shared_data("magpy/example5.sec");
    let calibration = dir.join("calibration.json");
    std::fs::write(
        &calibration,
        r#"{"matrix": [[1.0021, 0.0132, -0.0051], [-0.0127, 0.9984, 0.0023], [0.0049, -0.0018, 1.0012]], "offset": [12.5, -3.25, 7.75]}"#,
    )?;
    Ok((day, calibration))
}

/// Wall times (s) of whole `geomag correct` processes on the 1 Hz day, the median of `runs`:
/// (this executable running the command's function, the `geomag` binary when built beside).
///
/// # Errors
/// A run failed.
pub fn correct_whole_process(dir: &Path, runs: usize) -> Result<(f64, Option<f64>)> {
    let (day, calibration) = correct_inputs(dir)?;
    let args = |out: &str| {
        vec![
            "--variometer".to_string(),
            day.display().to_string(),
            "--calibration".to_string(),
            calibration.display().to_string(),
            "--out".to_string(),
            dir.join(out).display().to_string(),
        ]
    };
    let mut ours = Vec::new();
    for _ in 0..runs {
        let t = Instant::now();
        let mut p = Process::start("correct", &args("ours"))?;
        let fields = p.done()?;
        p.stop()?;
        ours.push(t.elapsed().as_secs_f64());
        // The day's corrected 1-s file and its one-minute values.
        if field(&fields, "files") != Some(2) {
            bail!("geomag correct wrote {fields:?}");
        }
    }
    let binary = std::env::current_exe()?
        .parent()
        .and_then(Path::parent)
        .map(|d| d.join("geomag"))
        .filter(|p| p.is_file());
    let binary_time = match binary {
        Some(bin) => {
            let mut times = Vec::new();
            for _ in 0..runs {
                let t = Instant::now();
                let status = std::process::Command::new(&bin)
                    .arg("correct")
                    .args(args("binary"))
                    .stdout(std::process::Stdio::null())
                    .status()?;
                times.push(t.elapsed().as_secs_f64());
                if !status.success() {
                    bail!("{} correct failed: {status}", bin.display());
                }
            }
            Some(median(&times))
        }
        None => None,
    };
    Ok((median(&ours), binary_time))
}

/// The numpy the bench installs when python3 lacks it, as `.ci/run` installs its packages.
const NUMPY: &str = "numpy==2.4.6";

/// Makes sure python3 imports numpy, installing [`NUMPY`] with pip when it does not; why not
/// when it cannot.
fn ensure_numpy() -> std::result::Result<(), String> {
    let importable = || {
        std::process::Command::new("python3")
            .args(["-c", "import numpy"])
            .stderr(std::process::Stdio::null())
            .status()
            .is_ok_and(|s| s.success())
    };
    if importable() {
        return Ok(());
    }
    println!("numpy missing: installing {NUMPY} with pip");
    let install = std::process::Command::new("python3")
        .args([
            "-m",
            "pip",
            "install",
            "--quiet",
            "--disable-pip-version-check",
            NUMPY,
        ])
        .output()
        .map_err(|e| format!("python3 does not run: {e}"))?;
    if install.status.success() && importable() {
        Ok(())
    } else {
        Err(format!(
            "pip could not install {NUMPY}: {}",
            String::from_utf8_lossy(&install.stderr).trim()
        ))
    }
}

/// The committed minimal numpy script doing the same job, whole process, median of `runs` (s);
/// `Err` saying why when numpy cannot be installed ([`ensure_numpy`]).
///
/// # Errors
/// The script ran and failed.
pub fn numpy_whole_process(dir: &Path, runs: usize) -> Result<std::result::Result<f64, String>> {
    if let Err(why) = ensure_numpy() {
        return Ok(Err(why));
    }
    let (day, calibration) = correct_inputs(dir)?;
    let script = PathBuf::from(format!(
        "{}/scripts/correct_numpy.py",
        env!("CARGO_MANIFEST_DIR")
    ));
    let mut times = Vec::new();
    for _ in 0..runs {
        let t = Instant::now();
        let status = std::process::Command::new("python3")
            .arg(&script)
            .arg(&day)
            .arg(&calibration)
            .arg(dir.join("numpy.sec"))
            .status()?;
        times.push(t.elapsed().as_secs_f64());
        if !status.success() {
            bail!("{} failed: {status}", script.display());
        }
    }
    Ok(Ok(median(&times)))
}

/// Median time (s) to parse the 1 Hz IAGA-2002 day already in memory, over `runs`.
///
/// # Errors
/// The file cannot be read or parsed.
pub fn iaga_parse(runs: usize) -> Result<(f64, usize)> {
    let path = crate::shared_data("magpy/example5.sec");
    let text = std::fs::read_to_string(&path).with_context(|| format!("{}", path.display()))?;
    let mut times = Vec::new();
    let mut rows = 0;
    for _ in 0..runs {
        let t = Instant::now();
        let file =
            IagaFile::parse(&text).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        times.push(t.elapsed().as_secs_f64());
        rows = file.times_ns.len();
    }
    Ok((median(&times), rows))
}
