//! Tells the binary which cargo profile built it (`eval::provenance`): `cfg!(debug_assertions)`
//! cannot, since the dev profile turns our crate's debug assertions off for the policy kernels.
fn main() {
    println!("cargo:rerun-if-changed=build.rs");
    println!("cargo:rustc-env=A2A_BUILD_PROFILE={}", std::env::var("PROFILE").unwrap_or_else(|_| "unknown".into()));
}
