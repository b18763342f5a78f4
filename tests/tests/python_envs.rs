//! The cocrit envs as Gymnasium envs (`envs/python`, the `cocrit_envs` package that
//! `deploy/setup.sh` builds and installs into .venv): its Python tests, run from the test
//! command (check_env on every env, the same trajectories as the Rust envs, the vector env's
//! autoreset).

#[test]
fn the_gymnasium_package_passes_its_python_tests() {
    cocrit_tests::python_tests_pass("envs/python/tests", 10);
}
