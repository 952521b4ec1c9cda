//! Runs a validated [`Model`] over one caller arena: no allocation, single-threaded,
//! deterministic. Each node's plan is rebuilt from the model as the node runs (a few hundred
//! nanoseconds of checks next to a kernel; it keeps the interpreter free of per-node storage).
//!
//! **Persistent exponential tables** (optional, TFLite Micro's persistent buffers): an arena
//! longer than [`Model::arena_bytes`] by [`Interpreter::table_bytes`] also holds one
//! exponential table per attention node (up to [`MAX_TABLES`]), past the model's plan, which
//! no other node touches. The first invoke fills each as far as its rows reach and later
//! invokes look up what is there (the table is a function of the node's plan, which is the same
//! on every invoke), instead of refilling one in the shared scratch each time: on the shipped
//! model about 125 000 of its 209 842 entries per frame. The outputs are the same bytes either
//! way; an arena without the room runs every node as before.

use super::error::ModelError;
use super::format::{Storage, TensorInfo, ALIGN};
use super::ops::{bind, Kind};
use super::Model;
use crate::kernels::concat::MAX_INPUTS;
use crate::kernels::{
    attention, channel_attention, concat, conv, deform, elementwise, fully_connected, grid_sample,
    l2_norm, layer_norm, lut, pad, pillars, pool, resize, slice, softmax, transpose_conv,
    voxel_pool,
};

/// Most attention nodes whose exponential tables an interpreter keeps (the rest fill one in
/// the scratch on every invoke, as without the room).
pub const MAX_TABLES: usize = 4;

/// Bytes between one persistent table and the next (and from the plan to the first).
const TABLE_ALIGN: usize = 64;

/// One attention node's persistent table: `len` i32 entries at arena byte `offset`, the first
/// `filled` of them written by earlier invokes. (Compact: the C API keeps the interpreter in
/// 512 bytes, with the model; a table past 4 GiB of arena is not kept.)
#[derive(Debug, Clone, Copy, Default)]
struct TableSlot {
    node: u16,
    offset: u32,
    len: u32,
    filled: u32,
}

/// A model bound to an arena.
#[derive(Debug)]
pub struct Interpreter<'m, 'a> {
    model: Model<'m>,
    arena: &'a mut [u8],
    /// The persistent tables: the first `table_count` slots.
    tables: [TableSlot; MAX_TABLES],
    table_count: usize,
}

/// The persistent tables of `model`'s attention nodes, laid out past its plan as far as
/// `room` bytes of arena reach (all of them where `room` is `usize::MAX`), and the arena bytes
/// they end at.
fn lay_out_tables(model: &Model<'_>, room: usize) -> ([TableSlot; MAX_TABLES], usize, usize) {
    let mut slots = [TableSlot::default(); MAX_TABLES];
    let mut end = model.arena_bytes();
    let mut k = 0;
    for n in 0..model.header().node_count {
        if k == MAX_TABLES {
            break;
        }
        // A node that does not bind fails its invoke anyway: no table.
        let Ok(node) = model.node(n) else { continue };
        let Ok(bound) = bind(model, n, &node, false) else {
            continue;
        };
        let Kind::Attention(p) = &bound.kind else {
            continue;
        };
        let len = p.softmax.exp_table_len();
        if len > softmax::MAX_EXP_TABLE {
            continue;
        }
        let offset = end.next_multiple_of(TABLE_ALIGN);
        let Some(next) = offset.checked_add(4 * len).filter(|&e| e <= room) else {
            break;
        };
        let (Ok(node), Ok(offset), Ok(len)) =
            (u16::try_from(n), u32::try_from(offset), u32::try_from(len))
        else {
            break;
        };
        slots[k] = TableSlot {
            node,
            offset,
            len,
            filled: 0,
        };
        (end, k) = (next, k + 1);
    }
    (slots, k, end)
}

/// The read-only pieces of the arena around a node's mutable ranges (its outputs and the
/// scratch), with their start offsets.
struct Rest<'x> {
    pieces: [(usize, &'x [u8]); 4],
}

impl<'x> Rest<'x> {
    fn get(&self, t: &TensorInfo) -> Option<&'x [u8]> {
        self.pieces.iter().find_map(|&(base, piece)| {
            let start = t.offset.checked_sub(base)?;
            piece.get(start..start + t.bytes)
        })
    }
}

/// Splits the arena into three mutable `(offset, len)` ranges (disjoint, as the plan
/// guarantees; empty ones allowed) and the read-only rest. `None` if two overlap or one leaves
/// the arena.
fn carve(arena: &mut [u8], ranges: [(usize, usize); 3]) -> Option<([&mut [u8]; 3], Rest<'_>)> {
    // The three ranges in arena order (three compare-and-swaps: a library sort would bring
    // index checks the optimizer cannot remove).
    let mut order = [(ranges[0], 0usize), (ranges[1], 1), (ranges[2], 2)];
    for (a, b) in [(0, 1), (1, 2), (0, 1)] {
        if order[a].0 > order[b].0 {
            order.swap(a, b);
        }
    }
    let mut rest: &mut [u8] = arena;
    let mut base = 0usize;
    let mut pieces: [(usize, &[u8]); 4] = [(0, &[]); 4];
    let mut outs: [&mut [u8]; 3] = [&mut [], &mut [], &mut []];
    for (k, &((start, len), i)) in order.iter().enumerate() {
        let gap = start.checked_sub(base)?;
        if gap > rest.len() {
            return None;
        }
        let (g, r) = core::mem::take(&mut rest).split_at_mut(gap);
        *pieces.get_mut(k)? = (base, &*g);
        if len > r.len() {
            return None;
        }
        let (o, r) = r.split_at_mut(len);
        *outs.get_mut(i)? = o;
        rest = r;
        base = start + len;
    }
    pieces[3] = (base, &*rest);
    Some((outs, Rest { pieces }))
}

impl<'m, 'a> Interpreter<'m, 'a> {
    /// Binds `model` to `arena` (at least [`Model::arena_bytes`], 16-byte aligned).
    pub fn new(model: Model<'m>, arena: &'a mut [u8]) -> Result<Self, ModelError> {
        if arena.len() < model.arena_bytes() {
            return Err(ModelError::ArenaTooSmall {
                needed: model.arena_bytes(),
                actual: arena.len(),
            });
        }
        if !(arena.as_ptr() as usize).is_multiple_of(ALIGN) {
            return Err(ModelError::ArenaMisaligned);
        }
        let (tables, table_count, _) = lay_out_tables(&model, arena.len());
        Ok(Interpreter {
            model,
            arena,
            tables,
            table_count,
        })
    }

    /// Arena bytes past [`Model::arena_bytes`] that hold a persistent exponential table for
    /// every attention node (up to [`MAX_TABLES`]; 0 for a model without attention): an arena
    /// of `arena_bytes() + table_bytes()` runs every attention node on its table (see the
    /// module's notes). Less room keeps the tables that fit, in node order.
    pub fn table_bytes(model: &Model<'_>) -> usize {
        let (_, _, end) = lay_out_tables(model, usize::MAX);
        end - model.arena_bytes()
    }

    /// How many attention nodes run on a persistent table in this arena.
    pub fn tables_kept(&self) -> usize {
        self.table_count
    }

    /// The model.
    pub fn model(&self) -> &Model<'m> {
        &self.model
    }

    /// Graph input `i`'s record.
    pub fn input_info(&self, i: usize) -> Result<TensorInfo, ModelError> {
        self.model.tensor(self.model.input_id(i)?)
    }

    /// Graph output `i`'s record.
    pub fn output_info(&self, i: usize) -> Result<TensorInfo, ModelError> {
        self.model.tensor(self.model.output_id(i)?)
    }

    /// Graph input `i`'s bytes, to fill before [`Interpreter::invoke`].
    pub fn input_mut(&mut self, i: usize) -> Result<&mut [u8], ModelError> {
        let t = self.input_info(i)?;
        self.arena
            .get_mut(t.offset..t.offset + t.bytes)
            .ok_or(ModelError::NoSuchTensor { index: i })
    }

    /// Graph output `i`'s bytes after [`Interpreter::invoke`].
    pub fn output(&self, i: usize) -> Result<&[u8], ModelError> {
        let t = self.output_info(i)?;
        self.arena
            .get(t.offset..t.offset + t.bytes)
            .ok_or(ModelError::NoSuchTensor { index: i })
    }

    /// Any arena tensor's current bytes (for per-layer debugging: valid while the plan keeps
    /// the tensor alive, i.e. right after the node that writes it for intermediates).
    pub fn tensor_bytes(&self, t: usize) -> Result<&[u8], ModelError> {
        let info = self.model.tensor(t)?;
        self.arena
            .get(info.offset..info.offset + info.bytes)
            .ok_or(ModelError::NoSuchTensor { index: t })
    }

    /// Runs every node in order.
    pub fn invoke(&mut self) -> Result<(), ModelError> {
        self.invoke_with(|_, _| {})
    }

    /// Runs every node, calling `after(node, output bytes)` after each (the per-layer hook
    /// `xalign check` uses).
    pub fn invoke_with(&mut self, mut after: impl FnMut(usize, &[u8])) -> Result<(), ModelError> {
        let h = *self.model.header();
        for n in 0..h.node_count {
            self.run_node(n)?;
            let node = self.model.node(n)?;
            let out = self.model.node_tensor(&node, node.inputs);
            after(n, self.tensor_bytes(out)?);
        }
        Ok(())
    }

    fn run_node(&mut self, n: usize) -> Result<(), ModelError> {
        let h = *self.model.header();
        let node = self.model.node(n)?;
        let bound = bind(&self.model, n, &node, false)?;
        let bad = ModelError::Overlap {
            a: n as u16,
            b: u16::MAX,
        };
        let out0 = (bound.output.offset, bound.output.bytes);
        let out1 = bound
            .second_output
            .map_or((out0.0 + out0.1, 0), |t| (t.offset, t.bytes));
        // The model's plan, and past it the persistent tables (which `carve` never hands out).
        let plan_bytes = self.model.arena_bytes().min(self.arena.len());
        let (planned, tables_area) = self.arena.split_at_mut(plan_bytes);
        let ([out, out1, scratch], rest) =
            carve(planned, [out0, out1, (h.scratch_offset, h.scratch_bytes)]).ok_or(bad)?;
        let out: &mut [i8] = bytemuck::cast_slice_mut(out);
        let mut ins: [&[i8]; MAX_INPUTS] = [&[]; MAX_INPUTS];
        for (k, slot) in ins.iter_mut().enumerate().take(bound.input_count) {
            let t = self.model.tensor(bound.inputs[k])?;
            // An input is an arena tensor, or a constant operand (add, mul) read in place.
            let bytes = match t.storage {
                Storage::Constant => Some(self.model.const_bytes(&t)),
                Storage::Arena => rest.get(&t),
            };
            *slot = bytemuck::cast_slice(bytes.ok_or(bad)?);
        }
        let kernel = |error| ModelError::Kernel {
            node: n as u16,
            error,
        };
        match &bound.kind {
            Kind::Conv(p) => conv::eval(p, ins[0], out, scratch),
            // Arena tensors are 16-byte aligned, so the i16 views hold for every parsed model.
            Kind::ConvI16(p) => {
                let out: &mut [i16] = bytemuck::try_cast_slice_mut(out).map_err(|_| bad)?;
                conv::eval_i16(p, ins[0], out, scratch)
            }
            Kind::ChannelAttention(p) => {
                channel_attention::eval(p, ins[0], ins[1], ins[2], out, scratch)
            }
            Kind::Deform(p) => {
                let offsets: &[i16] = bytemuck::try_cast_slice(ins[1]).map_err(|_| bad)?;
                let mask: Option<&[u8]> =
                    (bound.input_count == 3).then(|| bytemuck::cast_slice(ins[2]));
                deform::eval(p, ins[0], offsets, mask, out, scratch)
            }
            Kind::Fc(p) => fully_connected::eval(p, ins[0], out, scratch),
            Kind::Binary(p) => elementwise::eval(p, ins[0], ins[1], out),
            Kind::Pool(p) => pool::eval(p, ins[0], out),
            Kind::Resize(p) => resize::eval(p, ins[0], out),
            Kind::Concat(p) => concat::eval(p, ins.get(..bound.input_count).unwrap_or(&[]), out),
            Kind::Lut(p) => lut::eval(p, ins[0], out),
            Kind::Softmax(p, unsigned) => softmax::eval(p, ins[0], out).map(|()| {
                if *unsigned {
                    // q_u8 = q_i8 + 128: the same real value at zero point 0.
                    for v in out.iter_mut() {
                        *v = (*v as u8 ^ 0x80) as i8;
                    }
                }
            }),
            Kind::TransposeConv(p) => transpose_conv::eval(p, ins[0], out, scratch),
            Kind::LayerNorm(p) => layer_norm::eval(p, ins[0], out),
            Kind::GridSample(p) => grid_sample::eval(p, ins[0], out),
            Kind::Slice(p) => slice::eval(p, ins[0], out),
            Kind::Pad(p) => pad::eval(p, ins[0], out),
            Kind::L2Norm(p) => l2_norm::eval(p, ins[0], out),
            Kind::Attention(p) => {
                let kept = self.tables.get_mut(..self.table_count).unwrap_or(&mut []);
                let slot = kept.iter_mut().find(|t| t.node as usize == n);
                // The node's table, where it has one (and the bytes are there, i32-aligned:
                // `lay_out_tables` placed them so).
                let entries = slot.as_ref().and_then(|t| {
                    let from = (t.offset as usize).checked_sub(plan_bytes)?;
                    let to = from.checked_add(4 * t.len as usize)?;
                    bytemuck::try_cast_slice_mut::<u8, i32>(tables_area.get_mut(from..to)?).ok()
                });
                match (slot, entries) {
                    (Some(slot), Some(entries)) => {
                        let filled = slot.filled as usize;
                        let mut table =
                            softmax::simd::ExpTable::resume(&p.softmax, entries, filled)
                                .map_err(kernel)?;
                        let r = attention::eval_with_table(
                            p, ins[0], ins[1], ins[2], out, scratch, &mut table,
                        );
                        // Whatever the result, the entries written are the table's.
                        // (At most `len`, a u32.)
                        slot.filled = table.filled().min(u32::MAX as usize) as u32;
                        r
                    }
                    _ => attention::eval(p, ins[0], ins[1], ins[2], out, scratch),
                }
            }
            Kind::VoxelPool(p, t) => {
                voxel_pool::eval(p, t, bytemuck::cast_slice(ins[0]), ins[1], out, scratch)
            }
            Kind::Pillars(p) => {
                // The point bytes in use: the count input, clamped to the buffer.
                let count = ins[1];
                let n = if count.len() >= 4 {
                    i32::from_le_bytes([
                        count[0] as u8,
                        count[1] as u8,
                        count[2] as u8,
                        count[3] as u8,
                    ])
                } else {
                    0
                };
                let points: &[u8] = bytemuck::cast_slice(ins[0]);
                let used = &points[..(n.max(0) as usize).min(points.len())];
                pillars::eval(p, used, out, scratch).map(|st| {
                    let v = [
                        st.points,
                        st.trailing_bytes,
                        st.non_finite,
                        st.out_of_range,
                        st.pillar_overflow,
                        st.point_overflow,
                        st.kept,
                        st.pillars,
                    ];
                    for (d, s) in out1.chunks_exact_mut(4).zip(v) {
                        d.copy_from_slice(&(s.min(i32::MAX as usize) as i32).to_le_bytes());
                    }
                })
            }
        }
        .map_err(kernel)
    }
}
