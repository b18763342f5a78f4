//! Puts libtorch's library folder on the run-time search path of the launcher's binaries (they
//! check the algorithms' settings through the learner crate, which links libtorch), so they
//! start without LD_LIBRARY_PATH.
fn main() {
    if let Ok(lib) = std::env::var("DEP_TCH_LIBTORCH_LIB") {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{lib}");
    }
}
