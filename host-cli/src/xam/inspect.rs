//! `xalign inspect FILE.xam`: what a model holds and what it costs — nodes with their MACs,
//! tensors, constant bytes, and the arena next to the liveness lower bound computed from the
//! file's own live intervals (and the step, i.e. the node, where that bound is reached).

use super::builder::AlignedBytes;
use std::fmt::Write;
use xalign_core::model::{Model, Op, Storage};

/// Liveness lower bound of a parsed model: `(bytes, step)`, the largest sum of 16-aligned
/// arena tensors live at one step plus the scratch.
pub fn lower_bound(m: &Model<'_>) -> (usize, usize) {
    let h = m.header();
    let align = |v: usize| v.div_ceil(16) * 16;
    (0..=h.node_count + 1)
        .map(|s| {
            let live: usize = (0..h.tensor_count)
                .filter_map(|t| m.tensor(t).ok())
                .filter(|t| t.storage == Storage::Arena && t.live.0 <= s && s <= t.live.1)
                .map(|t| align(t.bytes))
                .sum();
            (live + align(h.scratch_bytes), s)
        })
        .max()
        .unwrap_or((0, 0))
}

/// Multiply-accumulates of node `n`.
pub fn macs(m: &Model<'_>, n: usize) -> u64 {
    let Ok(node) = m.node(n) else { return 0 };
    let t = |k| m.tensor(m.node_tensor(&node, k));
    match Op::from_code(node.op) {
        Some(Op::Conv2d) => match (t(1), t(node.inputs)) {
            (Ok(w), Ok(y)) => (y.elements() * w.dims[1] * w.dims[2] * w.dims[3]) as u64,
            _ => 0,
        },
        // The weighted sum, as a conv's (the sampling adds 4 per input channel and tap).
        Some(Op::DeformConv2d) => match (t(2), t(node.inputs)) {
            (Ok(w), Ok(y)) => (y.elements() * w.dims[1] * w.dims[2] * w.dims[3]) as u64,
            _ => 0,
        },
        Some(Op::TransposeConv2d) => match (t(0), t(1)) {
            (Ok(x), Ok(w)) => (x.elements() * w.dims[0] * w.dims[1] * w.dims[2]) as u64,
            _ => 0,
        },
        Some(Op::FullyConnected) => match (t(1), t(node.inputs)) {
            (Ok(w), Ok(y)) => (y.elements() * w.dims[1]) as u64,
            _ => 0,
        },
        // Q·Kᵀ and P·V: 2 · tokens² · width.
        Some(Op::Attention) => match t(node.inputs) {
            Ok(y) if y.rank > 0 && y.dims[y.rank - 1] > 0 => {
                let width = y.dims[y.rank - 1] as u64;
                let tokens = y.elements() as u64 / width;
                2 * tokens * tokens * width
            }
            _ => 0,
        },
        // S = q̂ᵀk̂ and P·V: 2 · tokens · d² per head, d = C / heads (one β per head).
        Some(Op::ChannelAttention) => match (t(node.inputs), t(3)) {
            (Ok(y), Ok(betas)) if y.rank > 0 && y.dims[y.rank - 1] > 0 => {
                let c = y.dims[y.rank - 1] as u64;
                let tokens = y.elements() as u64 / c;
                2 * tokens * c * c / (betas.elements() as u64).max(1)
            }
            _ => 0,
        },
        // Depth × context per kept frustum point.
        Some(Op::VoxelPool) => match (t(1), t(2)) {
            (Ok(ctx), Ok(entries)) if ctx.rank == 4 => (entries.elements() * ctx.dims[3]) as u64,
            _ => 0,
        },
        _ => 0,
    }
}

/// The report.
pub fn report(bytes: &[u8]) -> Result<String, String> {
    let owned = AlignedBytes::new(bytes);
    let m = Model::parse(owned.as_slice()).map_err(|e| e.to_string())?;
    let h = *m.header();
    let mut r = String::new();
    let _ = writeln!(
        r,
        ".xam {}.{}: {} bytes, {} nodes, {} tensors, {} inputs, {} outputs, CRC-32 {:08x}",
        1,
        h.version_minor,
        h.file_len,
        h.node_count,
        h.tensor_count,
        h.input_count,
        h.output_count,
        h.crc32
    );
    let _ = writeln!(r, "nodes:");
    let mut total = 0u64;
    for n in 0..h.node_count {
        let node = m.node(n).map_err(|e| e.to_string())?;
        let op = Op::from_code(node.op).map_or("?", |o| o.name());
        let out = m.node_tensor(&node, node.inputs);
        let info = m.tensor(out).map_err(|e| e.to_string())?;
        let mc = macs(&m, n);
        total += mc;
        let dims = &info.dims[..info.rank];
        let _ = writeln!(
            r,
            "  {n:>3} {op:<16} → {:<32} {:?}{}",
            m.tensor_name(out),
            dims,
            if mc > 0 {
                format!("  {:.3} MMAC", mc as f64 / 1e6)
            } else {
                String::new()
            }
        );
    }
    let consts: usize = (0..h.tensor_count)
        .filter_map(|t| m.tensor(t).ok())
        .filter(|t| t.storage == Storage::Constant)
        .map(|t| t.bytes)
        .sum();
    let (bound, step) = lower_bound(&m);
    let _ = writeln!(r, "MACs: {:.3} M per invoke", total as f64 / 1e6);
    let _ = writeln!(r, "constants (weights, bias, tables): {consts} bytes");
    let _ = writeln!(
        r,
        "arena: {} bytes (scratch {} at {}); liveness lower bound {} bytes ({:.3}×), reached at step {}{}",
        h.arena_bytes,
        h.scratch_bytes,
        h.scratch_offset,
        bound,
        h.arena_bytes as f64 / bound.max(1) as f64,
        step,
        if (1..=h.node_count).contains(&step) {
            let node = m.node(step - 1).map_err(|e| e.to_string())?;
            format!(" (node {} {})", step - 1, Op::from_code(node.op).map_or("?", |o| o.name()))
        } else if step == 0 {
            " (the graph inputs)".to_string()
        } else {
            " (the graph outputs)".to_string()
        }
    );
    let tables = xalign_core::model::Interpreter::table_bytes(&m);
    if tables > 0 {
        let _ = writeln!(
            r,
            "optional: {tables} more arena bytes keep the attention nodes' exponential tables across invokes"
        );
    }
    let _ = writeln!(r, "  live there:");
    for t in 0..h.tensor_count {
        let info = m.tensor(t).map_err(|e| e.to_string())?;
        if info.storage == Storage::Arena && info.live.0 <= step && step <= info.live.1 {
            let _ = writeln!(r, "    {:>8} bytes  {}", info.bytes, m.tensor_name(t));
        }
    }
    Ok(r)
}
