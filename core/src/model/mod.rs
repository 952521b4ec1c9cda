//! The `.xam` model: parse and validate ([`Model::parse`]), then run over one caller arena
//! ([`Interpreter`]). docs/model-format.md is the specification.
//!
//! `Model::parse` checks everything before anything runs — header, CRC-32, sections, every
//! tensor and node record, graph inputs and outputs, topological order and single assignment,
//! each node's kernel plan (shapes along every edge, quantization, parameters), the scratch each
//! kernel needs, and the memory plan itself (no two tensors live at the same time share a byte,
//! none overlaps the scratch, all inside the arena). A model that parses runs every node without
//! error on any input bytes; a hostile file gets a typed [`ModelError`], never a panic or an
//! out-of-bounds read.

pub mod error;
pub mod format;
pub mod interpreter;
pub mod ops;

pub use error::{Fault, ModelError};
pub use format::{DType, Header, NodeInfo, Quant, Storage, TensorInfo};
pub use interpreter::{Interpreter, MAX_TABLES};
pub use ops::Op;

use format::{Section, ALIGN, NODE_BYTES, TENSOR_BYTES};

/// A validated model borrowed from its bytes (which must start on a 16-byte boundary).
#[derive(Debug, Clone, Copy)]
pub struct Model<'m> {
    bytes: &'m [u8],
    header: Header,
}

impl<'m> Model<'m> {
    /// Parses and validates a model (see the module documentation for what is checked).
    pub fn parse(bytes: &'m [u8]) -> Result<Self, ModelError> {
        if cfg!(target_endian = "big") {
            return Err(ModelError::BigEndian);
        }
        if !(bytes.as_ptr() as usize).is_multiple_of(ALIGN) {
            return Err(ModelError::Misaligned);
        }
        let header = Header::parse(bytes)?;
        let m = Model { bytes, header };
        for t in 0..header.tensor_count {
            m.decode_tensor(t)?;
        }
        m.check_graph_io()?;
        m.check_nodes()?;
        m.check_memory_plan()?;
        Ok(m)
    }

    /// The header.
    pub fn header(&self) -> &Header {
        &self.header
    }

    /// Bytes the arena must hold.
    pub fn arena_bytes(&self) -> usize {
        self.header.arena_bytes
    }

    fn section(&self, s: Section) -> &'m [u8] {
        // In bounds by the parse; an empty slice rather than a panic path if not.
        let (off, len) = self.header.sections[s as usize];
        self.bytes.get(off..off.saturating_add(len)).unwrap_or(&[])
    }

    fn decode_tensor(&self, t: usize) -> Result<TensorInfo, ModelError> {
        let rec = self
            .section(Section::Tensors)
            .get(t.saturating_mul(TENSOR_BYTES)..)
            .and_then(|r| r.get(..TENSOR_BYTES))
            .ok_or(ModelError::NoSuchTensor { index: t })?;
        TensorInfo::decode(rec, t, &self.header)
    }

    /// Tensor `t`'s record (validated at parse).
    pub fn tensor(&self, t: usize) -> Result<TensorInfo, ModelError> {
        if t >= self.header.tensor_count {
            return Err(ModelError::NoSuchTensor { index: t });
        }
        self.decode_tensor(t)
    }

    /// Tensor `t`'s name (empty if the file has none or it is not UTF-8).
    pub fn tensor_name(&self, t: usize) -> &'m str {
        let Ok(info) = self.tensor(t) else { return "" };
        let names = self.section(Section::Names);
        names
            .get(info.name.0..info.name.0 + info.name.1)
            .and_then(|b| core::str::from_utf8(b).ok())
            .unwrap_or("")
    }

    /// Node `n`'s record.
    pub fn node(&self, n: usize) -> Result<NodeInfo, ModelError> {
        let missing = ModelError::Node {
            node: n as u16,
            fault: Fault::TensorId,
        };
        if n >= self.header.node_count {
            return Err(missing);
        }
        let nodes = self.section(Section::Nodes);
        let rec = crate::kernels::simd_util::chunk_at::<NODE_BYTES, u8>(nodes, n * NODE_BYTES)
            .ok_or(missing)?;
        NodeInfo::decode(rec, n, &self.header)
    }

    /// Tensor id of a node's `k`-th input (`k < inputs`) or output (`inputs + k`).
    pub fn node_tensor(&self, node: &NodeInfo, k: usize) -> usize {
        let io = self.section(Section::NodeIo);
        format::u16_at(io, 2 * (node.io_start + k)) as usize
    }

    /// Tensor id of graph input `i`.
    pub fn input_id(&self, i: usize) -> Result<usize, ModelError> {
        if i >= self.header.input_count {
            return Err(ModelError::NoSuchTensor { index: i });
        }
        Ok(format::u16_at(self.section(Section::GraphIo), 2 * i) as usize)
    }

    /// Tensor id of graph output `i`.
    pub fn output_id(&self, i: usize) -> Result<usize, ModelError> {
        if i >= self.header.output_count {
            return Err(ModelError::NoSuchTensor { index: i });
        }
        let at = 2 * (self.header.input_count + i);
        Ok(format::u16_at(self.section(Section::GraphIo), at) as usize)
    }

    /// Parameter bytes of a node (`len` bytes from its offset), if inside the section.
    pub(crate) fn params(&self, node: &NodeInfo, len: usize) -> Option<&'m [u8]> {
        self.section(Section::Params)
            .get(node.params_offset..node.params_offset.checked_add(len)?)
    }

    /// A constant tensor's bytes.
    pub(crate) fn const_bytes(&self, info: &TensorInfo) -> &'m [u8] {
        self.section(Section::Constants)
            .get(info.offset..info.offset.saturating_add(info.bytes))
            .unwrap_or(&[])
    }

    /// The bytes of constant tensor `t` (`None` for an arena tensor or a bad index): how a host
    /// reads data a model carries, e.g. its metadata.
    pub fn constant_data(&self, t: usize) -> Option<&'m [u8]> {
        let info = self.tensor(t).ok()?;
        (info.storage == Storage::Constant)
            .then(|| {
                self.section(Section::Constants)
                    .get(info.offset..info.offset.checked_add(info.bytes)?)
            })
            .flatten()
    }

    /// The per-channel scales of a per-channel tensor.
    pub fn channel_scales(&self, info: &TensorInfo) -> Option<&'m [f32]> {
        match info.quant {
            Quant::PerChannel { axis, scales } => bytemuck::try_cast_slice(
                self.section(Section::Constants)
                    .get(scales..scales + 4 * info.dims[axis])?,
            )
            .ok(),
            _ => None,
        }
    }

    fn check_graph_io(&self) -> Result<(), ModelError> {
        let h = &self.header;
        for i in 0..h.input_count + h.output_count {
            let id = format::u16_at(self.section(Section::GraphIo), 2 * i) as usize;
            let bad = ModelError::GraphIo { index: i as u16 };
            if id >= h.tensor_count {
                return Err(bad);
            }
            let info = self.decode_tensor(id)?;
            // Graph inputs are written at step 0, graph outputs needed to the last step.
            let live_ok = if i < h.input_count {
                info.live.0 == 0
            } else {
                info.live.1 == h.node_count + 1
            };
            if info.storage != Storage::Arena || !live_ok {
                return Err(bad);
            }
            // Graph inputs are distinct.
            if i < h.input_count
                && (0..i)
                    .any(|j| format::u16_at(self.section(Section::GraphIo), 2 * j) as usize == id)
            {
                return Err(bad);
            }
        }
        Ok(())
    }

    /// Order, single assignment, arity and every kernel plan.
    fn check_nodes(&self) -> Result<(), ModelError> {
        let h = &self.header;
        // Tensors written so far: graph inputs, then each node's output. A fixed bitmap.
        let mut written = [0u64; format::MAX_TENSORS / 64];
        // Ids are below MAX_TENSORS (the header check); `get` keeps the bitmap panic-free.
        let set = |w: &mut [u64; format::MAX_TENSORS / 64], t: usize| {
            if let Some(word) = w.get_mut(t / 64) {
                *word |= 1 << (t % 64);
            }
        };
        let get = |w: &[u64; format::MAX_TENSORS / 64], t: usize| {
            w.get(t / 64).is_some_and(|word| word >> (t % 64) & 1 == 1)
        };
        for i in 0..h.input_count {
            set(&mut written, self.input_id(i)?);
        }
        for n in 0..h.node_count {
            let node = self.node(n)?;
            let fault = |fault| ModelError::Node {
                node: n as u16,
                fault,
            };
            for k in 0..node.inputs + node.outputs {
                let t = self.node_tensor(&node, k);
                if t >= h.tensor_count {
                    return Err(fault(Fault::TensorId));
                }
                let info = self.decode_tensor(t)?;
                let is_const = info.storage == Storage::Constant;
                // Node n reads and writes at step n + 1; the declared interval must cover it.
                let step = n + 1;
                let bad_live = ModelError::Tensor {
                    tensor: t as u16,
                    fault: Fault::Order,
                };
                if k < node.inputs {
                    if !is_const && !get(&written, t) {
                        return Err(fault(Fault::Order));
                    }
                    if !(is_const || info.live.0 < step && step <= info.live.1) {
                        return Err(bad_live);
                    }
                } else if is_const || get(&written, t) {
                    return Err(fault(Fault::Redefined));
                } else if info.live.0 != step {
                    return Err(bad_live);
                }
            }
            for k in node.inputs..node.inputs + node.outputs {
                set(&mut written, self.node_tensor(&node, k));
            }
            let bound = ops::bind(self, n, &node, true)?;
            if bound.scratch_bytes() > h.scratch_bytes {
                return Err(ModelError::ScratchTooSmall {
                    node: n as u16,
                    needed: bound.scratch_bytes(),
                });
            }
        }
        for i in 0..h.output_count {
            if !get(&written, self.output_id(i)?) {
                return Err(ModelError::GraphIo {
                    index: (h.input_count + i) as u16,
                });
            }
        }
        Ok(())
    }

    /// No two arena tensors whose declared live intervals intersect share a byte, none touches
    /// the scratch. (The intervals themselves are checked against every read and write in
    /// [`Model::check_nodes`], so they cover the real lifetimes.) O(tensors²), no allocation.
    fn check_memory_plan(&self) -> Result<(), ModelError> {
        let h = &self.header;
        let scratch = (h.scratch_offset, h.scratch_offset + h.scratch_bytes);
        let disjoint = |a: (usize, usize), b: (usize, usize)| a.1 <= b.0 || b.1 <= a.0;
        for a in 0..h.tensor_count {
            let ta = self.decode_tensor(a)?;
            if ta.storage != Storage::Arena {
                continue;
            }
            let ra = (ta.offset, ta.offset + ta.bytes);
            if h.scratch_bytes > 0 && !disjoint(ra, scratch) {
                return Err(ModelError::Overlap {
                    a: a as u16,
                    b: u16::MAX,
                });
            }
            for b in a + 1..h.tensor_count {
                let tb = self.decode_tensor(b)?;
                let rb = (tb.offset, tb.offset + tb.bytes);
                let same_time = ta.live.0 <= tb.live.1 && tb.live.0 <= ta.live.1;
                if tb.storage == Storage::Arena && same_time && !disjoint(ra, rb) {
                    return Err(ModelError::Overlap {
                        a: a as u16,
                        b: b as u16,
                    });
                }
            }
        }
        Ok(())
    }
}
