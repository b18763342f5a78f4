//! The report (`deploy/report.sh`, `deploy/experiments/report.py`): its Python tests on
//! fabricated run dirs (the table's aggregation, every figure a PNG of the expected size,
//! index.html linking only what exists, unfinished and foreign run dirs left out with a warning;
//! table.py's means and spreads of summary.json figures).

#[test]
fn the_report_passes_its_python_tests() {
    cocrit_tests::python_tests_pass("deploy/experiments/tests", 4);
}
