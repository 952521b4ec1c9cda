//! Writes `.xam` files (docs/model-format.md): tensors, nodes and constants in, the memory plan
//! from [`super::planner`], bytes out. The writer of the format the core's `Model::parse` reads.

use super::planner::{plan, Buffer, Plan};
use xalign_core::model::format::{
    crc32, ALIGN, HEADER_BYTES, MAGIC, MAX_GRAPH_IO, MAX_NODES, MAX_TENSORS, NODE_BYTES, SECTIONS,
    TENSOR_BYTES, VERSION_MAJOR, VERSION_MINOR,
};
use xalign_core::model::{DType, Op};

/// Quantization of a tensor as written.
#[derive(Debug, Clone, PartialEq)]
pub enum QuantSpec {
    /// Raw integers.
    None,
    /// `(scale, zero point)`.
    PerTensor(f32, i32),
    /// Symmetric per channel along `axis`.
    PerChannel {
        /// Axis.
        axis: usize,
        /// One scale per channel.
        scales: Vec<f32>,
    },
}

/// A tensor to write: constant data, or an arena tensor the planner places.
#[derive(Debug, Clone)]
pub struct TensorSpec {
    /// Name (for `inspect` and `check`).
    pub name: String,
    /// Element type.
    pub dtype: DType,
    /// Dims (rank 1..=4).
    pub dims: Vec<usize>,
    /// Quantization.
    pub quant: QuantSpec,
    /// Constant bytes, or `None` for an arena tensor.
    pub data: Option<Vec<u8>>,
}

impl TensorSpec {
    /// Bytes of the data.
    pub fn bytes(&self) -> usize {
        self.dims.iter().product::<usize>() * self.dtype.size()
    }
}

/// A node to write.
#[derive(Debug, Clone)]
pub struct NodeSpec {
    /// Op.
    pub op: Op,
    /// Input tensor ids.
    pub inputs: Vec<usize>,
    /// Output tensor id.
    pub output: usize,
    /// A second output (pillars' statistics).
    pub second_output: Option<usize>,
    /// Parameter words (`op.param_words()` of them).
    pub params: Vec<i32>,
    /// Scratch bytes the node's kernel needs (from its plan).
    pub scratch: usize,
}

/// A whole model before writing.
#[derive(Debug, Clone, Default)]
pub struct ModelSpec {
    /// Tensors; ids are indices.
    pub tensors: Vec<TensorSpec>,
    /// Nodes in execution order.
    pub nodes: Vec<NodeSpec>,
    /// Graph input ids.
    pub inputs: Vec<usize>,
    /// Graph output ids.
    pub outputs: Vec<usize>,
}

impl ModelSpec {
    /// The lowest minor version that holds this model, never above the reader's own
    /// [`VERSION_MINOR`]: 1.3 for the deformable conv and the i16 / u8 outputs it reads (an i16
    /// conv, a u8 table), an FC written as a map and constant add / mul operands, 1.2 for the slice and L2-norm ops, 1.1 otherwise. Every older reader
    /// rejects what a newer minor version adds, so each file names the oldest that reads it.
    pub fn minor_version(&self) -> u16 {
        let out_type = |n: &NodeSpec| self.tensors.get(n.output).map(|t| t.dtype);
        let needs_1_3 = self.nodes.iter().any(|n| {
            matches!(n.op, Op::DeformConv2d | Op::ChannelAttention | Op::Pad)
                || (n.op == Op::Conv2d && out_type(n) == Some(DType::I16))
                || (n.op == Op::Lut && out_type(n) == Some(DType::U8))
                || (n.op == Op::FullyConnected && self.reshaped_fc(n))
                || (matches!(n.op, Op::Add | Op::Mul)
                    && n.inputs
                        .iter()
                        .any(|&i| self.tensors.get(i).is_some_and(|t| t.data.is_some())))
        });
        let needs_1_2 = self
            .nodes
            .iter()
            .any(|n| matches!(n.op, Op::Slice | Op::L2Norm));
        let minor = if needs_1_3 {
            3
        } else if needs_1_2 {
            2
        } else {
            1
        };
        minor.min(VERSION_MINOR)
    }

    /// An FC whose output's last dim is not its units (a row written as a map).
    fn reshaped_fc(&self, n: &NodeSpec) -> bool {
        let units = n
            .inputs
            .get(1)
            .and_then(|&w| self.tensors.get(w)?.dims.first().copied());
        let last = self
            .tensors
            .get(n.output)
            .and_then(|t| t.dims.last().copied());
        units != last
    }

    /// Adds a tensor, returns its id.
    pub fn add(&mut self, t: TensorSpec) -> usize {
        self.tensors.push(t);
        self.tensors.len() - 1
    }

    /// Live intervals of the arena tensors in steps (0 = graph inputs written, n + 1 = node n).
    pub fn buffers(&self) -> Vec<Buffer> {
        let last_step = self.nodes.len() + 1;
        let mut first = vec![None; self.tensors.len()];
        let mut last = vec![0usize; self.tensors.len()];
        for &i in &self.inputs {
            first[i] = Some(0);
        }
        for (n, node) in self.nodes.iter().enumerate() {
            for &i in &node.inputs {
                last[i] = last[i].max(n + 1);
            }
            for o in std::iter::once(node.output).chain(node.second_output) {
                first[o] = Some(n + 1);
                last[o] = last[o].max(n + 1);
            }
        }
        for &o in &self.outputs {
            last[o] = last_step;
        }
        self.tensors
            .iter()
            .enumerate()
            .filter(|(_, t)| t.data.is_none())
            .filter_map(|(i, t)| {
                first[i].map(|f| Buffer {
                    id: i,
                    bytes: t.bytes(),
                    first: f,
                    last: last[i].max(f),
                })
            })
            .collect()
    }

    /// Plans memory and writes the file. The format's limits and every tensor id are checked
    /// before anything is written (a count past them would wrap in its 16-bit field). The
    /// compilers then parse the result with the core's reader (`compile::check_written`), so a
    /// file the reader would refuse is an error, never output.
    pub fn write(&self) -> Result<(Vec<u8>, Plan), String> {
        let limits = [
            ("tensors", self.tensors.len(), 1, MAX_TENSORS),
            ("nodes", self.nodes.len(), 0, MAX_NODES),
            ("graph inputs", self.inputs.len(), 1, MAX_GRAPH_IO),
            ("graph outputs", self.outputs.len(), 1, MAX_GRAPH_IO),
        ];
        for (what, n, lo, hi) in limits {
            if !(lo..=hi).contains(&n) {
                return Err(format!(
                    "the graph has {n} {what}; a .xam holds {lo} to {hi}"
                ));
            }
        }
        if let Some(n) = self
            .nodes
            .iter()
            .find(|n| n.inputs.len() > u8::MAX as usize)
        {
            return Err(format!("{}: {} inputs", n.op.name(), n.inputs.len()));
        }
        let ids = self.nodes.iter().flat_map(|n| {
            n.inputs
                .iter()
                .chain(std::iter::once(&n.output))
                .chain(&n.second_output)
        });
        if let Some(id) = ids
            .chain(&self.inputs)
            .chain(&self.outputs)
            .find(|&&id| id >= self.tensors.len())
        {
            return Err(format!(
                "tensor id {id} named, the graph has {} tensors",
                self.tensors.len()
            ));
        }
        let scratch = self.nodes.iter().map(|n| n.scratch).max().unwrap_or(0);
        let buffers = self.buffers();
        let p = plan(&buffers, scratch, self.nodes.len() + 1);
        let mut arena_offset = vec![0usize; self.tensors.len()];
        let mut live = vec![(0usize, 0usize); self.tensors.len()];
        for (b, &off) in buffers.iter().zip(&p.offsets) {
            arena_offset[b.id] = off;
            live[b.id] = (b.first, b.last);
        }
        // Sections after the header, each 16-aligned.
        let pad = |v: &mut Vec<u8>| v.resize(v.len().div_ceil(ALIGN) * ALIGN, 0);
        let mut consts = Vec::new();
        let mut names = Vec::new();
        let mut tensors = Vec::new();
        for (i, t) in self.tensors.iter().enumerate() {
            if t.dims.is_empty() || t.dims.len() > 4 {
                return Err(format!("tensor {} ({}): rank {}", i, t.name, t.dims.len()));
            }
            let mut rec = [0u8; TENSOR_BYTES];
            rec[0] = t.dtype.code();
            rec[1] = t.dims.len() as u8;
            let offset = match &t.data {
                Some(d) => {
                    if d.len() != t.bytes() {
                        return Err(format!("tensor {} ({}): data length", i, t.name));
                    }
                    rec[2] = 1;
                    pad(&mut consts);
                    let o = consts.len();
                    consts.extend_from_slice(d);
                    o
                }
                None => arena_offset[i],
            };
            for k in 0..4 {
                let d = t.dims.get(k).copied().unwrap_or(1) as u32;
                rec[4 + 4 * k..8 + 4 * k].copy_from_slice(&d.to_le_bytes());
            }
            rec[20..24].copy_from_slice(&(offset as u32).to_le_bytes());
            rec[24..28].copy_from_slice(&(t.bytes() as u32).to_le_bytes());
            match &t.quant {
                QuantSpec::None => {}
                QuantSpec::PerTensor(s, z) => {
                    rec[3] = 1;
                    rec[28..32].copy_from_slice(&s.to_bits().to_le_bytes());
                    rec[32..36].copy_from_slice(&z.to_le_bytes());
                }
                QuantSpec::PerChannel { axis, scales } => {
                    rec[3] = 2;
                    pad(&mut consts);
                    let o = consts.len();
                    for s in scales {
                        consts.extend_from_slice(&s.to_le_bytes());
                    }
                    rec[36..40].copy_from_slice(&(o as u32).to_le_bytes());
                    rec[40] = *axis as u8;
                }
            }
            let name = t.name.as_bytes();
            let name = &name[..name.len().min(u16::MAX as usize)];
            rec[42..44].copy_from_slice(&(name.len() as u16).to_le_bytes());
            rec[44..48].copy_from_slice(&(names.len() as u32).to_le_bytes());
            names.extend_from_slice(name);
            rec[48..50].copy_from_slice(&(live[i].0 as u16).to_le_bytes());
            rec[50..52].copy_from_slice(&(live[i].1 as u16).to_le_bytes());
            tensors.extend_from_slice(&rec);
        }
        pad(&mut consts);
        let mut nodes = Vec::new();
        let mut node_io = Vec::new();
        let mut params = Vec::new();
        for n in &self.nodes {
            if n.params.len() != n.op.param_words() {
                return Err(format!(
                    "{}: {} parameter words",
                    n.op.name(),
                    n.params.len()
                ));
            }
            let mut rec = [0u8; NODE_BYTES];
            rec[0..2].copy_from_slice(&(n.op as u16).to_le_bytes());
            rec[4] = n.inputs.len() as u8;
            rec[5] = 1 + n.second_output.is_some() as u8;
            rec[8..12].copy_from_slice(&((node_io.len() / 2) as u32).to_le_bytes());
            rec[12..16].copy_from_slice(&(params.len() as u32).to_le_bytes());
            for &t in n
                .inputs
                .iter()
                .chain(std::iter::once(&n.output))
                .chain(&n.second_output)
            {
                node_io.extend_from_slice(&(t as u16).to_le_bytes());
            }
            for w in &n.params {
                params.extend_from_slice(&w.to_le_bytes());
            }
            nodes.extend_from_slice(&rec);
        }
        let mut graph_io = Vec::new();
        for &t in self.inputs.iter().chain(&self.outputs) {
            graph_io.extend_from_slice(&(t as u16).to_le_bytes());
        }
        let bodies: [&[u8]; SECTIONS] = [
            &tensors, &nodes, &node_io, &graph_io, &params, &consts, &names,
        ];
        let mut file = vec![0u8; HEADER_BYTES];
        let mut table = [(0u32, 0u32); SECTIONS];
        for (k, b) in bodies.iter().enumerate() {
            pad(&mut file);
            table[k] = (file.len() as u32, b.len() as u32);
            file.extend_from_slice(b);
        }
        pad(&mut file);
        if file.len() > u32::MAX as usize {
            return Err("model larger than 4 GiB".into());
        }
        file[0..4].copy_from_slice(&MAGIC);
        file[4..6].copy_from_slice(&VERSION_MAJOR.to_le_bytes());
        file[6..8].copy_from_slice(&self.minor_version().to_le_bytes());
        let len = file.len() as u32;
        file[8..12].copy_from_slice(&len.to_le_bytes());
        file[16..20].copy_from_slice(&(p.arena_bytes as u32).to_le_bytes());
        file[20..24].copy_from_slice(&(p.scratch_offset as u32).to_le_bytes());
        file[24..28].copy_from_slice(&(scratch as u32).to_le_bytes());
        file[28..30].copy_from_slice(&(self.tensors.len() as u16).to_le_bytes());
        file[30..32].copy_from_slice(&(self.nodes.len() as u16).to_le_bytes());
        file[32..34].copy_from_slice(&(self.inputs.len() as u16).to_le_bytes());
        file[34..36].copy_from_slice(&(self.outputs.len() as u16).to_le_bytes());
        for (k, (o, l)) in table.iter().enumerate() {
            file[40 + 8 * k..44 + 8 * k].copy_from_slice(&o.to_le_bytes());
            file[44 + 8 * k..48 + 8 * k].copy_from_slice(&l.to_le_bytes());
        }
        let crc = crc32(&file[16..]);
        file[12..16].copy_from_slice(&crc.to_le_bytes());
        Ok((file, p))
    }
}

/// The largest arena the host allocates (1 GiB): a `.xam` may declare up to 4 GiB, far past any
/// model this engine runs (the shipped ones need under 2 MiB), and the host does not take a
/// file's word for that much memory.
pub const MAX_HOST_ARENA: usize = 1 << 30;

/// An arena the host could not, or would not, allocate.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ArenaAllocError {
    pub bytes: usize,
}

impl std::fmt::Display for ArenaAllocError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "the model's arena of {} bytes cannot be allocated (the host's limit is {} bytes)",
            self.bytes, MAX_HOST_ARENA
        )
    }
}

impl std::error::Error for ArenaAllocError {}

impl From<ArenaAllocError> for String {
    fn from(e: ArenaAllocError) -> Self {
        e.to_string()
    }
}

/// Owned model bytes on a 16-byte boundary (what `Model::parse` requires): a `Vec<u128>`
/// backing store viewed as bytes.
pub struct AlignedBytes {
    words: Vec<u128>,
    len: usize,
}

impl AlignedBytes {
    /// Copies `bytes` into aligned storage.
    pub fn new(bytes: &[u8]) -> Self {
        let mut words = vec![0u128; bytes.len().div_ceil(16)];
        bytemuck::cast_slice_mut::<u128, u8>(&mut words)[..bytes.len()].copy_from_slice(bytes);
        AlignedBytes {
            words,
            len: bytes.len(),
        }
    }
    /// A zeroed aligned buffer of `len` bytes, or [`ArenaAllocError`] where the memory cannot
    /// be had: for an arena whose size a model file declares, which must not abort the process.
    pub fn try_zeroed(len: usize) -> Result<Self, ArenaAllocError> {
        if len > MAX_HOST_ARENA {
            return Err(ArenaAllocError { bytes: len });
        }
        let mut words = Vec::new();
        words
            .try_reserve_exact(len.div_ceil(16))
            .map_err(|_| ArenaAllocError { bytes: len })?;
        words.resize(len.div_ceil(16), 0u128);
        Ok(AlignedBytes { words, len })
    }

    /// A zeroed aligned buffer (an arena).
    pub fn zeroed(len: usize) -> Self {
        AlignedBytes {
            words: vec![0u128; len.div_ceil(16)],
            len,
        }
    }
    /// The bytes.
    pub fn as_slice(&self) -> &[u8] {
        &bytemuck::cast_slice(&self.words)[..self.len]
    }
    /// The bytes, mutable.
    pub fn as_mut_slice(&mut self) -> &mut [u8] {
        &mut bytemuck::cast_slice_mut(&mut self.words)[..self.len]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec(tensors: usize) -> ModelSpec {
        let mut m = ModelSpec {
            tensors: Vec::new(),
            nodes: Vec::new(),
            inputs: Vec::new(),
            outputs: Vec::new(),
        };
        // Tensor 0 is the arena input and output; the others are constants.
        for k in 0..tensors {
            m.add(TensorSpec {
                name: format!("t{k}"),
                dtype: DType::I8,
                dims: vec![1],
                quant: QuantSpec::None,
                data: (k > 0).then(|| vec![0]),
            });
        }
        m.inputs.push(0);
        m.outputs.push(0);
        m
    }

    #[test]
    fn counts_past_the_format_are_refused_before_they_wrap() {
        // 4097 tensors would be written as 1 in the u16 field.
        let e = spec(MAX_TENSORS + 1).write().unwrap_err();
        assert!(e.contains("4097 tensors") && e.contains("1 to 4096"), "{e}");
        let mut m = spec(1);
        m.outputs = vec![0; MAX_GRAPH_IO + 1];
        let e = m.write().unwrap_err();
        assert!(e.contains("17 graph outputs"), "{e}");
    }

    #[test]
    fn what_the_reader_refuses_is_caught_by_the_compilers_check() {
        // Per-channel scales along an axis the tensor does not have: the writer lays it out,
        // the reader refuses it, and check_written (which both compilers call) says so.
        let mut m = spec(2);
        m.tensors[1].quant = QuantSpec::PerChannel {
            axis: 3,
            scales: vec![1.0],
        };
        let (bytes, _) = m.write().unwrap();
        assert!(crate::xam::compile::check_written(&bytes).is_err());
        let (plain, _) = spec(2).write().unwrap();
        assert!(crate::xam::compile::check_written(&plain).is_ok());
        // A graph input naming a tensor that does not exist is refused before the layout.
        let mut m = spec(2);
        m.inputs = vec![9];
        let e = m.write().unwrap_err();
        assert!(
            e.contains("tensor id 9 named, the graph has 2 tensors"),
            "{e}"
        );
    }
}
