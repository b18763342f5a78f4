//! Puts libtorch's library folder on the run-time search path of the fuzz targets (the
//! checkpoint target links the learner, hence libtorch), as learner/build.rs does for the
//! learner's binaries.
fn main() {
    if let Ok(lib) = std::env::var("DEP_TCH_LIBTORCH_LIB") {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{lib}");
    }
}
