//! Build script of the packages whose binaries link libtorch (`laplass`, `laplass-gcs`): records
//! where libtorch's shared libraries are as the binaries' run path, so that a built binary
//! (`target/release/laplass-gcs`) runs without the user setting `LD_LIBRARY_PATH`.
//!
//! `scripts/libtorch.sh` exports `LAPLASS_TORCH_LIB` (the directory it found or installed); a
//! build without it (a user's own libtorch on the loader's path) adds nothing.

fn main() {
    // Only this variable matters (cargo rebuilds the script itself when it changes).
    println!("cargo:rerun-if-env-changed=LAPLASS_TORCH_LIB");
    let windows = std::env::var("CARGO_CFG_TARGET_OS").is_ok_and(|os| os == "windows");
    match std::env::var("LAPLASS_TORCH_LIB") {
        Ok(lib) if !lib.is_empty() && !windows => println!("cargo:rustc-link-arg=-Wl,-rpath,{lib}"),
        _ => {}
    }
}
