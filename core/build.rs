//! Picks the conv kernel's VNNI tile (`src/kernels/conv/vnni.rs`) from the target features
//! enabled at compile time (e.g. `-C target-cpu=native`): `cfg(vnni512)` with AVX-512 F/BW and
//! VNNI, else `cfg(vnni256)` with AVX2 and AVX-VNNI; either sets `cfg(vnni_conv)`. One name for
//! one long `cfg(all(...))`. Likewise `cfg(avx512_elementwise)` (AVX-512 F with double
//! rounding: the sixteen-lane add and mul, `src/kernels/elementwise/avx512.rs`) and
//! `cfg(avx512_vbmi)` (AVX-512 BW and VBMI: the concat look-ups, `src/kernels/concat/avx512.rs`).
fn main() {
    println!("cargo::rustc-check-cfg=cfg(vnni_conv)");
    println!("cargo::rustc-check-cfg=cfg(vnni512)");
    println!("cargo::rustc-check-cfg=cfg(vnni256)");
    println!("cargo::rustc-check-cfg=cfg(avx2_conv)");
    println!("cargo::rustc-check-cfg=cfg(avx512_elementwise)");
    println!("cargo::rustc-check-cfg=cfg(avx512_vbmi)");
    let arch = std::env::var("CARGO_CFG_TARGET_ARCH").unwrap_or_default();
    let features = std::env::var("CARGO_CFG_TARGET_FEATURE").unwrap_or_default();
    let has = |f: &str| features.split(',').any(|x| x == f);
    let x86 = arch == "x86_64";
    let v512 = x86 && has("avx512f") && has("avx512bw") && has("avx512vnni");
    let v256 = x86 && !v512 && has("avx2") && has("avxvnni");
    if v512 {
        println!("cargo::rustc-cfg=vnni512");
    }
    if v256 {
        println!("cargo::rustc-cfg=vnni256");
    }
    if v512 || v256 {
        println!("cargo::rustc-cfg=vnni_conv");
    }
    // Without either VNNI, AVX2 builds run the conv on `vpmaddwd` (`src/kernels/conv/avx2.rs`).
    if x86 && !v512 && !v256 && has("avx2") {
        println!("cargo::rustc-cfg=avx2_conv");
    }
    // `avx512_util::mbqm` is the double-rounding formula only.
    let single_rounding = std::env::var_os("CARGO_FEATURE_SINGLE_ROUNDING").is_some();
    if x86 && has("avx512f") && !single_rounding {
        println!("cargo::rustc-cfg=avx512_elementwise");
    }
    if x86 && has("avx512bw") && has("avx512vbmi") {
        println!("cargo::rustc-cfg=avx512_vbmi");
    }
}
