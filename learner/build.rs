//! Puts libtorch's library folder on the run-time search path of the learner's binaries and
//! tests, so they start without LD_LIBRARY_PATH (torch-sys reports the folder it linked).
fn main() {
    if let Ok(lib) = std::env::var("DEP_TCH_LIBTORCH_LIB") {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{lib}");
    }
}
