//! Sets `cfg(vnni_conv)` when the target has AVX-512 F/BW and VNNI enabled at compile time (e.g.
//! `-C target-cpu=native` on a machine with `avx512_vnni`): the conv kernel's `vpdpbusd` path
//! (`src/kernels/conv/vnni.rs`) is then compiled in. One name for one long `cfg(all(...))`.
fn main() {
    println!("cargo::rustc-check-cfg=cfg(vnni_conv)");
    let arch = std::env::var("CARGO_CFG_TARGET_ARCH").unwrap_or_default();
    let features = std::env::var("CARGO_CFG_TARGET_FEATURE").unwrap_or_default();
    let has = |f: &str| features.split(',').any(|x| x == f);
    if arch == "x86_64" && has("avx512f") && has("avx512bw") && has("avx512vnni") {
        println!("cargo::rustc-cfg=vnni_conv");
    }
}
