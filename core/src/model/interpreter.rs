//! Runs a validated [`Model`] over one caller arena: no allocation, single-threaded,
//! deterministic. Each node's plan is rebuilt from the model as the node runs (a few hundred
//! nanoseconds of checks next to a kernel; it keeps the interpreter free of per-node storage).

use super::error::ModelError;
use super::format::{TensorInfo, ALIGN};
use super::ops::{bind, Kind};
use super::Model;
use crate::kernels::concat::MAX_INPUTS;
use crate::kernels::{
    concat, conv, elementwise, fully_connected, grid_sample, layer_norm, lut, pool, resize,
    softmax, transpose_conv, voxel_pool,
};

/// A model bound to an arena.
#[derive(Debug)]
pub struct Interpreter<'m, 'a> {
    model: Model<'m>,
    arena: &'a mut [u8],
}

/// The three read-only pieces of the arena around the two mutable ranges of a node (its
/// output and the scratch), with their start offsets.
struct Rest<'x> {
    pieces: [(usize, &'x [u8]); 3],
}

impl<'x> Rest<'x> {
    fn get(&self, t: &TensorInfo) -> Option<&'x [u8]> {
        self.pieces.iter().find_map(|&(base, piece)| {
            let start = t.offset.checked_sub(base)?;
            piece.get(start..start + t.bytes)
        })
    }
}

/// Splits the arena into the mutable `a` and `b` ranges (disjoint, as the plan guarantees) and
/// the read-only rest. `None` if they overlap or leave the arena.
#[allow(clippy::type_complexity)]
fn carve(
    arena: &mut [u8],
    a: (usize, usize),
    b: (usize, usize),
) -> Option<(&mut [u8], &mut [u8], Rest<'_>)> {
    let swap = b.0 < a.0;
    let (first, second) = if swap { (b, a) } else { (a, b) };
    if first.0 + first.1 > second.0 || second.0 + second.1 > arena.len() {
        return None;
    }
    let (head, rest) = arena.split_at_mut(first.0);
    let (r1, rest) = rest.split_at_mut(first.1);
    let (mid, rest) = rest.split_at_mut(second.0 - first.0 - first.1);
    let (r2, tail) = rest.split_at_mut(second.1);
    let rest = Rest {
        pieces: [
            (0, &*head),
            (first.0 + first.1, &*mid),
            (second.0 + second.1, &*tail),
        ],
    };
    Some(if swap { (r2, r1, rest) } else { (r1, r2, rest) })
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
        if arena.as_ptr() as usize % ALIGN != 0 {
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
        let (out, scratch, rest) = carve(
            self.arena,
            (bound.output.offset, bound.output.bytes),
            (h.scratch_offset, h.scratch_bytes),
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
            Kind::Concat(p) => concat::eval(p, &ins[..bound.input_count], out),
            Kind::Lut(p) => lut::eval(p, ins[0], out),
            Kind::Softmax(p) => softmax::eval(p, ins[0], out),
            Kind::TransposeConv(p) => transpose_conv::eval(p, ins[0], out, scratch),
            Kind::LayerNorm(p) => layer_norm::eval(p, ins[0], out),
            Kind::GridSample(p) => grid_sample::eval(p, ins[0], out),
            Kind::VoxelPool(p, t) => {
                voxel_pool::eval(p, t, bytemuck::cast_slice(ins[0]), ins[1], out, scratch)
            }
        }
        .map_err(kernel)
    }
}
