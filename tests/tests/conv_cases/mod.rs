//! The conv fast paths' fixed-shape edge cases against the reference, shared by the test
//! binaries that run them on each tile: `simd_vs_reference` (the build's AVX-512 VNNI or
//! portable tile) and `conv_amx` (the AMX tile, where the CPU and OS allow it).
#![allow(dead_code)]

use xalign_core::kernels::{conv, fully_connected, transpose_conv};
use xalign_core::tensor::Requant;
use xalign_core::{Padding, Shape4};

/// Deterministic pseudo-random bytes (xorshift), for the fixed-shape edge cases below.
pub fn noise(n: usize, seed: u64) -> Vec<i8> {
    let mut s = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    (0..n)
        .map(|_| {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            (s >> 24) as i8
        })
        .collect()
}

/// One conv case of the edge tests below: seeded noise input and weights, a bias and a
/// per-channel requantization that leave most outputs unclamped, the reference against the
/// fast path at each of `scratch` (garbage-filled scratch sizes, from the plan).
fn check_conv_case(
    params: conv::Conv2dParams,
    input: Shape4,
    filter: Shape4,
    zp: i32,
    scratch: impl Fn(&conv::Conv2dPlan<'_>) -> Vec<usize>,
    what: &str,
) {
    let cout = filter.n as i32;
    let epilogue = ConvEpilogue {
        bias: (0..cout).map(|c| c * 997 - 20_000).collect(),
        mult: (0..cout).map(|c| (1 << 30) + c * 12_345).collect(),
        shift: (0..cout).map(|c| -8 - c % 5).collect(),
        output_zero_point: -5,
    };
    check_conv_epilogue(params, input, filter, zp, &epilogue, scratch, what);
}

/// Bias and requantization of a [`check_conv_epilogue`] case.
struct ConvEpilogue {
    bias: Vec<i32>,
    mult: Vec<i32>,
    shift: Vec<i32>,
    output_zero_point: i32,
}

/// [`check_conv_case`] with the given bias and requantization.
fn check_conv_epilogue(
    params: conv::Conv2dParams,
    input: Shape4,
    filter: Shape4,
    zp: i32,
    ep: &ConvEpilogue,
    scratch: impl Fn(&conv::Conv2dPlan<'_>) -> Vec<usize>,
    what: &str,
) {
    let cout = filter.n;
    let seed = (input.w * 1000 + input.c * 10 + cout) as u64 * 256 + (zp + 128) as u64;
    let x = noise(input.n * input.h * input.w * input.c, seed);
    let wts = noise(filter.n * filter.h * filter.w * filter.c, seed + 1);
    check_conv_data(params, input, filter, zp, &x, &wts, ep, scratch, what);
}

/// [`check_conv_epilogue`] on the given input `x` and weights `wts`.
#[allow(clippy::too_many_arguments)]
fn check_conv_data(
    params: conv::Conv2dParams,
    input: Shape4,
    filter: Shape4,
    zp: i32,
    x: &[i8],
    wts: &[i8],
    ep: &ConvEpilogue,
    scratch: impl Fn(&conv::Conv2dPlan<'_>) -> Vec<usize>,
    what: &str,
) {
    let bias = &ep.bias;
    let rq = Requant {
        multipliers: &ep.mult,
        shifts: &ep.shift,
        output_zero_point: ep.output_zero_point,
        act_min: -128,
        act_max: 127,
    };
    let plan = conv::Conv2dPlan::new(params, input, zp, filter, wts, Some(bias), rq).unwrap();
    let o = plan.output;
    let n = o.n * o.h * o.w * o.c;
    let mut a = vec![0i8; n];
    conv::reference::eval(&plan, x, &mut a).unwrap();
    for bytes in scratch(&plan) {
        // Garbage in the scratch: no path may depend on its contents. Also from an odd
        // address: nothing may depend on where the scratch lies (the packed weights placed in
        // it find their own cache-line boundary).
        for skip in [0, 1] {
            let (mut b, mut sc) = (vec![1i8; n], vec![0x5Au8; bytes + skip]);
            conv::simd::eval(&plan, x, &mut b, &mut sc[skip..]).unwrap();
            assert_eq!(a, b, "{what}, zp {zp}, scratch {bytes} from +{skip}");
        }
    }
    // The outputs are not all clamped: the case exercises the arithmetic.
    assert!(a.iter().any(|&v| v != -128 && v != 127), "{what}");
}

/// The shapes the random cases rarely reach, on whatever fast path the build has (the portable
/// `wide` path, or the AVX-512 VNNI tile under `-C target-cpu=native`): output rows of 4k, 4k + 1,
/// 4k + 2 and 4k + 3 pixels (quads plus the pair / single remainder), rows of k = 64·m and
/// 64·m + r bytes (masked tails), channel counts that are not a multiple of four, two groups,
/// padding on every side, and the extreme input zero points (−128 makes `x − zp` reach 255;
/// 127 makes the padded taps' `zp + 128` reach 255).
pub fn conv_fast_path_edges_equal_reference() {
    let mut cases = 0;
    for (w, cin, cout, groups, k) in [
        (9, 64, 70, 1, 1),
        (10, 48, 33, 1, 3),
        (11, 7, 5, 1, 3),
        (12, 96, 16, 2, 3),
        (5, 130, 9, 1, 1),
        (4, 1, 3, 1, 5),
        // The AVX-512 broadcast tile (one group; the rows above give it partial last blocks of
        // 6, 1 and 5 channels): k a multiple of 4 and not, one and several passes of four
        // blocks, and packed weights at the 128 KiB limit (k = 504, 256 channels: 129 024
        // bytes). Past it the call runs in passes over groups of output channels, each packed
        // in turn: k = 513 (12 blocks, then 4), k = 3024 (the paper's fuser, 336 channels:
        // two blocks per pass, then a partial one), a 1×1 of 2100 (three blocks per pass:
        // 3, 3, 1); and k = 8199, where one block is past the limit: the four-channel tile.
        (9, 40, 32, 1, 3),
        (6, 13, 48, 1, 3),
        (5, 56, 256, 1, 3),
        (5, 57, 256, 1, 3),
        (6, 336, 40, 1, 3),
        (5, 2100, 100, 1, 1),
        (5, 911, 20, 1, 3),
        // The AVX2 tile (builds without VNNI; `conv/avx2.rs`): k = 3024 over 11 pixels is a
        // segment of 8 patches, then 3 (a partial group of four); k = 4096 is its longest row
        // (one 16-channel block per pass, 17 channels: a last block of 1), k = 4097 the
        // portable path.
        (11, 336, 20, 1, 3),
        (5, 4096, 17, 1, 1),
        (5, 4097, 3, 1, 1),
    ] {
        for zp in [-128, -1, 0, 127] {
            let params = conv::Conv2dParams {
                padding: Padding {
                    top: k / 2,
                    bottom: k / 2,
                    left: k / 2,
                    right: k / 2,
                },
                groups,
                ..conv::Conv2dParams::default()
            };
            check_conv_case(
                params,
                Shape4::new(2, 3, w, cin),
                Shape4::new(cout, k, k, cin / groups),
                zp,
                |plan| vec![plan.scratch_bytes],
                &format!("w {w}, cin {cin}, cout {cout}, groups {groups}, k {k}"),
            );
            cases += 1;
        }
    }
    assert_eq!(cases, 64);
}

/// The AVX2 builds' Winograd F(2×2, 3×3) path (`conv/winograd.rs`: dense 3×3, stride 1,
/// dilation 1, 32 to 256 input channels; every other build runs the same cases on its own
/// tile). Output rows and columns odd (the last tiles hang over) and of one pixel; no padding,
/// asymmetric padding, and padding of 2 and 3 (windows, whole tiles and the first and last
/// columns outside the input); input channels at and past sixteen-lane chunks and odd (32,
/// 33, 47, 48, 64, 96, 112, 113, 120, 130), at the limits (256: segments of eight tiles, 20
/// tiles a row here) and past them (257 and 31: the direct tile); output channels on each
/// tile shape (8 and fewer: 8 lanes; 17, 20, 24, 33, 40 and 48 over at most 170 input
/// channels: 24; 16, 256, and 24 over 256 input channels, whose 24-channel packing would pass
/// the buffer: 16, with 256 over 130 channels in 16 passes). Each at the extreme zero points, on noise and on the largest
/// sums the format allows: `x − zp` = ±255 or a checkerboard of 0 and 255 against output
/// channels whose weights are all −128 or all 127, which reach the transforms' bounds
/// (|U| = 1152) and interior sums of ±9·C·255·128.
pub fn winograd_edges_equal_reference() {
    let mut cases = 0;
    // (h, w, cin, cout, [top, bottom, left, right])
    for (h, w, cin, cout, pad) in [
        (5, 7, 32, 17, [1, 1, 1, 1]),
        (6, 9, 47, 8, [0, 0, 0, 0]),
        (1, 1, 33, 24, [1, 1, 1, 1]),
        (4, 1, 33, 5, [2, 0, 1, 1]),
        (3, 6, 48, 40, [3, 3, 3, 3]),
        (7, 4, 64, 33, [0, 2, 2, 0]),
        (3, 40, 256, 24, [1, 1, 1, 1]),
        (2, 5, 130, 256, [1, 1, 1, 1]),
        (3, 9, 257, 9, [1, 1, 1, 1]),
        (5, 6, 31, 16, [1, 1, 1, 1]),
        // Channel counts either side of 2^25 / (9·255·128) ≈ 114, where exact recovery from
        // a larger Winograd tile's 576·S would end (docs/performance.md, twelfth session).
        (9, 10, 112, 20, [1, 1, 1, 1]),
        (7, 5, 113, 16, [1, 1, 1, 1]),
        (4, 5, 120, 16, [1, 1, 1, 1]),
        (6, 11, 96, 48, [1, 0, 0, 1]),
    ] {
        let params = conv::Conv2dParams {
            padding: Padding {
                top: pad[0],
                bottom: pad[1],
                left: pad[2],
                right: pad[3],
            },
            ..conv::Conv2dParams::default()
        };
        let (input, filter) = (Shape4::new(2, h, w, cin), Shape4::new(cout, 3, 3, cin));
        for zp in [-128, 127] {
            let what = format!("winograd {h}x{w}, {cin} -> {cout}, pad {pad:?}, noise");
            check_conv_case(params, input, filter, zp, |p| vec![p.scratch_bytes], &what);
            cases += 1;
        }
        // Extremes: input at one end of int8 against its zero point at the other (`x − zp` =
        // ±255, or 0 / 255 on a checkerboard), every weight of an output channel −128 or 127
        // (by channel), so that the interior sums reach ±9·C·255·128.
        let c = cout as i32;
        let ep = ConvEpilogue {
            bias: (0..c).map(|c| c * 7 - 50).collect(),
            mult: (0..c).map(|c| (1 << 30) + c * 4_321).collect(),
            shift: (0..c).map(|c| -20 - c % 4).collect(),
            output_zero_point: 3,
        };
        let wts: Vec<i8> = (0..cout * 9 * cin)
            .map(|i| if (i / (9 * cin)) % 3 == 0 { 127 } else { -128 })
            .collect();
        for (zp, pattern) in [(-128, 0), (127, 1), (-128, 2)] {
            let x: Vec<i8> = (0..2 * h * w * cin)
                .map(|i| {
                    let (px, c) = (i / cin, i % cin);
                    match pattern {
                        0 => 127,
                        1 => -128,
                        _ if (px % w + px / w + c) % 2 == 0 => 127,
                        _ => -128,
                    }
                })
                .collect();
            let what =
                format!("winograd {h}x{w}, {cin} -> {cout}, pad {pad:?}, extremes {pattern}");
            check_conv_data(
                params,
                input,
                filter,
                zp,
                &x,
                &wts,
                &ep,
                |p| vec![p.scratch_bytes],
                &what,
            );
            cases += 1;
        }
    }
    assert_eq!(cases, 70);
}

/// Depthwise convolutions with channel multiplier 1 (AVX-512 builds run them sixteen channels
/// per vector, `conv/depthwise512.rs`; AVX2 builds eight, `conv/depthwise_avx2.rs`; elsewhere
/// the portable path): channel counts below, at and past one 16-lane block and with a tail
/// (1, 15, 16, 17, 40, 256), around the AVX2 path's blocks and quads of blocks (7, 8, 33, 72),
/// and past both paths' tables (1025: the portable path); 3×3 and 5×5, stride 2, dilation 2, one-sided
/// padding (border pixels with fewer taps), the extreme input zero points, and the epilogue's
/// extremes (multipliers 0 to i32::MAX, shifts −31 to +30, wrapping biases).
pub fn depthwise_edges_equal_reference() {
    let mut cases = 0;
    // (channels, kernel, stride, dilation, [top, bottom, left, right], w)
    for (c, k, stride, dil, pad, w) in [
        (1, 3, 1, 1, [1, 1, 1, 1], 9),
        (15, 3, 1, 1, [1, 1, 1, 1], 7),
        (16, 3, 2, 1, [1, 1, 1, 1], 10),
        (17, 5, 1, 1, [2, 2, 2, 2], 8),
        (40, 3, 1, 2, [2, 0, 0, 2], 9),
        // The AVX2 path's eight-lane blocks, four at a time: one block short, one, a quad
        // and a tail, two quads and a block.
        (7, 3, 1, 1, [1, 1, 1, 1], 9),
        (8, 3, 2, 1, [0, 1, 0, 1], 8),
        (33, 3, 1, 1, [1, 1, 1, 1], 7),
        (72, 3, 1, 1, [1, 1, 1, 1], 5),
        (256, 3, 1, 1, [1, 1, 1, 1], 6),
        (1025, 3, 1, 1, [1, 1, 1, 1], 3),
    ] {
        for zp in [-128, 0, 127] {
            let params = conv::Conv2dParams {
                stride_h: stride,
                stride_w: stride,
                dilation_h: dil,
                dilation_w: dil,
                padding: Padding {
                    top: pad[0],
                    bottom: pad[1],
                    left: pad[2],
                    right: pad[3],
                },
                groups: c,
            };
            let (input, filter) = (Shape4::new(2, 5, w, c), Shape4::new(c, k, k, 1));
            let what = format!("depthwise {c} ch, {k}x{k}, s {stride}, d {dil}");
            check_conv_case(params, input, filter, zp, |p| vec![p.scratch_bytes], &what);
            cases += 1;
        }
        let ch = c as i32;
        let ep = ConvEpilogue {
            // (Channel 0 gets a plain bias, 2^30 and −9: the one-channel case is not all
            // clamped.)
            bias: (0..ch)
                .map(|i| match (i + 2) % 3 {
                    0 => i32::MAX - i,
                    1 => i32::MIN + i,
                    _ => i * 1_001 - 7_000,
                })
                .collect(),
            mult: (0..ch)
                .map(|i| [0, 1, 1 << 30, i32::MAX, 1_518_500_250][(i as usize + 2) % 5])
                .collect(),
            shift: (0..ch)
                .map(|i| [-31, -9, 0, 7, 30, -3][(i as usize + 1) % 6])
                .collect(),
            output_zero_point: 127,
        };
        let params = conv::Conv2dParams {
            padding: Padding {
                top: 1,
                bottom: 1,
                left: 1,
                right: 1,
            },
            groups: c,
            ..conv::Conv2dParams::default()
        };
        check_conv_epilogue(
            params,
            Shape4::new(1, 4, 7, c),
            Shape4::new(c, 3, 3, 1),
            -7,
            &ep,
            |p| vec![p.scratch_bytes],
            &format!("depthwise {c} ch, epilogue extremes"),
        );
        cases += 1;
    }
    assert_eq!(cases, 44);
}

/// The epilogue at the edges of what a plan accepts, on every tile (the AVX-512 broadcast tile
/// with full and partial 16-channel blocks, from patches and from row windows, and the
/// four-channel tile of a grouped conv): per-channel multipliers 0, 1, 2^30, i32::MAX and
/// between, shifts from −31 (right shifts of 31, the mask wrapping to i32::MAX) through 0 to
/// +30 (left shifts that wrap), biases near both ends of i32 (the bias add wraps), and output
/// zero points −128 and 127. The sixteen-lane epilogue reads per-channel shift parts and the
/// odd lanes' multipliers from tables (`avx512_util::requantize_prepared`); a table entry off
/// by one channel shows here.
pub fn conv_epilogue_extremes_equal_reference() {
    const MULTS: [i32; 8] = [
        0,
        1,
        1 << 30,
        i32::MAX,
        1_518_500_250,
        1 << 29,
        77,
        i32::MAX - 1,
    ];
    const SHIFTS: [i32; 11] = [-31, -30, -17, -9, -1, 0, 1, 7, 13, 30, -5];
    let mut cases = 0;
    // (cin, cout, groups, kernel, window scratch)
    for (cin, cout, groups, k, windows) in [
        (24, 40, 1, 3, false),
        (24, 40, 1, 3, true),
        (16, 27, 1, 1, false),
        (12, 22, 2, 3, false),
        // AVX2 builds: the Winograd path (3×3 over at least 32 channels).
        (32, 40, 1, 3, false),
    ] {
        for out_zp in [-128, 127] {
            let c = cout as i32;
            let ep = ConvEpilogue {
                bias: (0..c)
                    .map(|c| match c % 4 {
                        0 => i32::MAX - c * 1_000,
                        1 => i32::MIN + c * 1_000,
                        _ => (c - 20) * 5_003,
                    })
                    .collect(),
                mult: (0..cout).map(|c| MULTS[c % MULTS.len()]).collect(),
                shift: (0..cout).map(|c| SHIFTS[c % SHIFTS.len()]).collect(),
                output_zero_point: out_zp,
            };
            let params = conv::Conv2dParams {
                padding: Padding {
                    top: k / 2,
                    bottom: k / 2,
                    left: k / 2,
                    right: k / 2,
                },
                groups,
                ..conv::Conv2dParams::default()
            };
            let sizes = |plan: &conv::Conv2dPlan<'_>| {
                let extra = if windows { plan.window_bytes } else { 0 };
                vec![plan.scratch_bytes + extra]
            };
            check_conv_epilogue(
                params,
                Shape4::new(1, 4, 37, cin),
                Shape4::new(cout, k, k, cin / groups),
                -3,
                &ep,
                sizes,
                &format!("cin {cin}, cout {cout}, groups {groups}, k {k}, out zp {out_zp}"),
            );
            cases += 1;
        }
    }
    assert_eq!(cases, 10);
}

/// The AVX-512 broadcast tile (and the AMX tile) reading patches in place from row windows (one
/// group, no horizontal dilation): rows of several 32-pixel window segments with a partial last
/// one and a pixel tail, stride 2, vertical dilation, a single kernel row of 9 bytes (no whole
/// dwords), several rows of 9 and 15 bytes (padded to whole dwords in the packed weights), 5×5,
/// and padding so wide that whole segments lie outside the input, at the extreme zero points;
/// with the windows' optional scratch and at the plan's minimum. Every build runs it: AVX2
/// builds read the same cases from their i16 row windows (`conv/avx2.rs`, on the stack: rows
/// too wide for it run in segments, the 2100-channel 1×1 in two; odd `stride_w·cin`, the
/// 3-channel stride-1 rows, gather per pixel), builds without either test the gather.
pub fn conv_row_windows_equal_reference() {
    let mut cases = 0;
    // (w, cin, cout, kh, kw, stride, dilation_h, [top, bottom, left, right])
    for (w, cin, cout, kh, kw, stride, dil, pad) in [
        (77, 8, 20, 3, 3, 1, 1, [1, 1, 1, 1]),
        (70, 24, 24, 3, 3, 2, 1, [1, 1, 1, 1]),
        (40, 3, 16, 1, 3, 1, 1, [0, 0, 1, 1]),
        (9, 4, 17, 3, 3, 1, 2, [2, 2, 0, 0]),
        (3, 4, 16, 3, 3, 1, 1, [1, 1, 1, 70]),
        (50, 12, 33, 5, 5, 1, 1, [2, 2, 2, 2]),
        (36, 4, 8, 3, 4, 1, 1, [1, 1, 40, 0]),
        // Kernel rows that are not whole dwords (padded in the packed weights): the shipped
        // model's first conv (3 channels, 3×3, stride 2) and 15-byte rows.
        (96, 3, 24, 3, 3, 2, 1, [1, 1, 1, 1]),
        (30, 5, 16, 3, 3, 1, 1, [1, 1, 1, 1]),
        // 1×1: the shipped model's 48 → 6 head and 112 → 48, stride 2 over 3-byte rows, a padded
        // 1×1 at 64 outputs, and wide ones (96 → 130: one 4-block pass and a partial one;
        // 256 → 256: four passes, 64 dwords per row).
        (100, 48, 6, 1, 1, 1, 1, [0, 0, 0, 0]),
        (37, 112, 48, 1, 1, 1, 1, [0, 0, 0, 0]),
        (33, 3, 16, 1, 1, 2, 1, [0, 0, 0, 0]),
        (20, 7, 64, 1, 1, 1, 1, [1, 1, 2, 1]),
        (35, 96, 130, 1, 1, 1, 1, [0, 0, 0, 0]),
        (18, 256, 256, 1, 1, 1, 1, [0, 0, 1, 1]),
        // Packed weights past 128 KiB, in passes over groups of output channels: the paper's
        // 3×3 336 → 40 (two blocks per pass, then a partial one) and a 1×1 2100 → 100 (three
        // blocks per pass: the 6-pixel VNNI tile's width, and the AMX tile's three accumulators).
        (20, 336, 40, 3, 3, 1, 1, [1, 1, 1, 1]),
        (21, 2100, 100, 1, 1, 1, 1, [0, 0, 0, 0]),
    ] {
        for zp in [-128, 0, 127] {
            let params = conv::Conv2dParams {
                stride_h: stride,
                stride_w: stride,
                dilation_h: dil,
                padding: Padding {
                    top: pad[0],
                    bottom: pad[1],
                    left: pad[2],
                    right: pad[3],
                },
                ..conv::Conv2dParams::default()
            };
            // The windows take scratch past the plan's minimum (which still runs: the gather),
            // and packed weights past 128 KiB more past them (without it: passes).
            let sizes = |plan: &conv::Conv2dPlan<'_>| {
                assert!(plan.window_bytes > 0);
                // Only the two cases past 128 KiB (336 and 2100 channels in) have them.
                assert_eq!(plan.packed_bytes > 0, plan.input.c >= 336);
                let windows = plan.scratch_bytes + plan.window_bytes;
                let big = (plan.packed_bytes > 0).then_some(windows + plan.packed_bytes);
                big.into_iter()
                    .chain([windows, plan.scratch_bytes])
                    .collect()
            };
            check_conv_case(
                params,
                Shape4::new(2, 7, w, cin),
                Shape4::new(cout, kh, kw, cin),
                zp,
                sizes,
                &format!("w {w}, cin {cin}, cout {cout}, {kh}x{kw}, s {stride}"),
            );
            cases += 1;
        }
    }
    assert_eq!(cases, 51);
}

/// The fully connected entry (`fully_connected::eval`), which VNNI builds route through the 1×1
/// convolution tile for four rows or more: every row count around the pixel quad and the
/// shipped model's 625 tokens, depths and unit counts off and on the 16-lane blocks, extreme
/// zero points, per-channel and per-tensor requantization; at the route's scratch and at the
/// stated minimum.
pub fn fully_connected_entry_equals_reference() {
    let mut cases = 0;
    for (rows, depth, units) in [
        (1, 7, 3),
        (3, 64, 16),
        (4, 64, 16),
        (5, 33, 48),
        (9, 128, 64),
        (13, 100, 49),
        (625, 64, 64),
        (625, 64, 128),
        (7, 300, 1030),
    ] {
        for (zp, per_channel) in [(-128, true), (0, false), (127, true)] {
            let seed = (rows * 10_000 + depth * 10 + units) as u64 * 256 + (zp + 128) as u64;
            let x = noise(rows * depth, seed);
            let w = noise(units * depth, seed + 1);
            let bias: Vec<i32> = (0..units as i32).map(|c| c * 311 - 9_000).collect();
            let n = if per_channel { units } else { 1 };
            let mult: Vec<i32> = (0..n as i32).map(|c| (1 << 30) + c * 7_919).collect();
            let shift: Vec<i32> = (0..n as i32).map(|c| -7 - c % 4).collect();
            let rq = Requant {
                multipliers: &mult,
                shifts: &shift,
                output_zero_point: 3,
                act_min: -128,
                act_max: 127,
            };
            let plan = fully_connected::MatMulPlan::fully_connected(
                rows,
                depth,
                units,
                zp,
                &w,
                0,
                Some(&bias),
                rq,
            )
            .unwrap();
            let (mut a, mut b) = (vec![0i8; rows * units], vec![1i8; rows * units]);
            let mut scratch = vec![0u8; plan.fast_scratch_bytes()];
            fully_connected::reference::eval_matmul(&plan, &x, &w, &mut a).unwrap();
            fully_connected::eval(&plan, &x, &mut b, &mut scratch).unwrap();
            assert_eq!(a, b, "rows {rows}, depth {depth}, units {units}, zp {zp}");
            // The stated minimum (the `wide` matmul): the same bytes.
            b.fill(1);
            let min = &mut scratch[..plan.scratch_bytes];
            fully_connected::eval(&plan, &x, &mut b, min).unwrap();
            assert_eq!(
                a, b,
                "minimum scratch: rows {rows}, depth {depth}, units {units}"
            );
            assert!(a.iter().any(|&v| v != -128 && v != 127));
            cases += 1;
        }
    }
    assert_eq!(cases, 27);
}

/// Transposed convs with stride = kernel and no padding (the X-FF up-projection), which VNNI
/// builds run as one 1×1 conv per kernel phase when the scratch holds the conv's: square and
/// non-square phases, the shipped model's 4×4 64→48, two batches, runs of input pixels longer
/// than one 32 KiB output buffer, extreme zero points, with and without bias; at a roomy scratch
/// and at the plan's own.
pub fn transpose_conv_phases_equal_reference() {
    let mut cases = 0;
    for (n, h, w, k, cin, cout) in [
        (1, 5, 5, (4, 4), 64, 48),
        (2, 3, 7, (2, 3), 9, 17),
        (1, 1, 1, (1, 1), 3, 1),
        (1, 30, 30, (2, 2), 16, 40),
    ] {
        for (zp, with_bias) in [(-128, true), (127, false), (0, true)] {
            let params = transpose_conv::TransposeConvParams {
                stride_h: k.0,
                stride_w: k.1,
                dilation_h: 1,
                dilation_w: 1,
                padding: Padding::default(),
                output_padding_h: 0,
                output_padding_w: 0,
            };
            let is = Shape4::new(n, h, w, cin);
            let fs = Shape4::new(cout, k.0, k.1, cin);
            let seed = (h * 1000 + w * 10 + cin) as u64 * 512 + (zp + 128) as u64;
            let x = noise(n * h * w * cin, seed);
            let wt = noise(cout * k.0 * k.1 * cin, seed + 1);
            let bias: Vec<i32> = (0..cout as i32).map(|c| c * 523 - 7_000).collect();
            let mult: Vec<i32> = (0..cout as i32).map(|c| (1 << 30) + c * 4_099).collect();
            let shift: Vec<i32> = (0..cout as i32).map(|c| -7 - c % 3).collect();
            let rq = Requant {
                multipliers: &mult,
                shifts: &shift,
                output_zero_point: -2,
                act_min: -128,
                act_max: 127,
            };
            let b = with_bias.then_some(bias.as_slice());
            let plan =
                transpose_conv::TransposeConvPlan::new(params, is, zp, fs, &wt, b, rq).unwrap();
            let o = plan.output;
            assert_eq!((o.h, o.w), (h * k.0, w * k.1));
            let len = o.n * o.h * o.w * o.c;
            let (mut a, mut got) = (vec![0i8; len], vec![1i8; len]);
            transpose_conv::reference::eval(&plan, &x, &mut a).unwrap();
            // 1 MiB more, as the interpreter's shared scratch: the phases' 1×1 convs then read
            // row windows (at most 64 outputs); 4 KiB more: the phases without windows.
            for scratch_len in [
                plan.scratch_bytes + (1 << 20),
                plan.scratch_bytes + 4096,
                plan.scratch_bytes,
            ] {
                got.fill(1);
                let mut scratch = vec![0u8; scratch_len];
                transpose_conv::simd::eval(&plan, &x, &mut got, &mut scratch).unwrap();
                assert_eq!(
                    a, got,
                    "{h}×{w}, k {k:?}, {cin}→{cout}, zp {zp}, {scratch_len} B"
                );
            }
            assert!(a.iter().any(|&v| v != -128 && v != 127));
            cases += 1;
        }
    }
    assert_eq!(cases, 12);
}
