//! Runs a validated [`Model`] over one caller arena: no allocation, single-threaded,
//! deterministic. Each node's plan is rebuilt from the model as the node runs (a few hundred
//! nanoseconds of checks next to a kernel; it keeps the interpreter free of per-node storage).

use super::error::ModelError;
use super::format::{TensorInfo, ALIGN};
use super::ops::{bind, Kind};
use super::Model;
use crate::kernels::concat::MAX_INPUTS;
use crate::kernels::{
    attention, concat, conv, elementwise, fully_connected, grid_sample, layer_norm, lut, pillars,
    pool, resize, softmax, transpose_conv, voxel_pool,
};

/// A model bound to an arena.
#[derive(Debug)]
pub struct Interpreter<'m, 'a> {
    model: Model<'m>,
    arena: &'a mut [u8],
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
        Ok(Interpreter { model, arena })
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
        let ([out, out1, scratch], rest) = carve(
            self.arena,
            [out0, out1, (h.scratch_offset, h.scratch_bytes)],
        )
        .ok_or(bad)?;
        let out: &mut [i8] = bytemuck::cast_slice_mut(out);
        let mut ins: [&[i8]; MAX_INPUTS] = [&[]; MAX_INPUTS];
        for (k, slot) in ins.iter_mut().enumerate().take(bound.input_count) {
            let t = self.model.tensor(bound.inputs[k])?;
            *slot = bytemuck::cast_slice(rest.get(&t).ok_or(bad)?);
        }
        let kernel = |error| ModelError::Kernel {
            node: n as u16,
            error,
        };
        match &bound.kind {
            Kind::Conv(p) => conv::eval(p, ins[0], out, scratch),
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
            Kind::Attention(p) => attention::eval(p, ins[0], ins[1], ins[2], out, scratch),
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
