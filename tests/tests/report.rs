//! The report (`deploy/report.sh`, `deploy/experiments/report.py`): its Python tests on
//! fabricated run dirs (the table's aggregation, every figure a PNG of the expected size,
//! index.html linking only what exists, unfinished and foreign run dirs left out with a warning).

use std::path::Path;
use std::process::Command;

#[test]
fn the_report_passes_its_python_tests() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let out = Command::new(std::env::var_os("COCRIT_PYTHON").unwrap_or_else(|| "python3".into()))
        .args(["-m", "unittest", "discover", "-v", "-s", "deploy/experiments/tests"])
        .current_dir(&root)
        .output()
        .expect("starting python (deploy/setup.sh installs matplotlib into .venv)");
    let text = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "the report's tests failed:\n{text}");
    let ran: usize = text.lines().find_map(|l| l.strip_prefix("Ran ")).and_then(|l| l.split(' ').next()).and_then(|n| n.parse().ok()).unwrap_or(0);
    assert!(ran >= 3 && !text.contains("skipped"), "too few tests ran, or some were skipped:\n{text}");
}
