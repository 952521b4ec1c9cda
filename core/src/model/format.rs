//! The `.xam` container: header, sections and fixed-size records, read field by field from
//! little-endian bytes (docs/model-format.md is the specification; this is its reader).
//! Nothing here trusts the file: every offset, length and count is checked before use.

use super::error::{Fault, ModelError};

/// File magic.
pub const MAGIC: [u8; 4] = *b"XAM\x01";
/// Major version this reader accepts.
pub const VERSION_MAJOR: u16 = 1;
/// Highest minor version this reader accepts.
pub const VERSION_MINOR: u16 = 3;
/// Header bytes.
pub const HEADER_BYTES: usize = 96;
/// Bytes of one tensor record.
pub const TENSOR_BYTES: usize = 64;
/// Bytes of one node record.
pub const NODE_BYTES: usize = 16;
/// Alignment of sections, constants and arena tensors.
pub const ALIGN: usize = 16;
/// Most tensors a model may declare (ids are `u16`).
pub const MAX_TENSORS: usize = 4096;
/// Most nodes.
pub const MAX_NODES: usize = 4096;
/// Most graph inputs and outputs, each.
pub const MAX_GRAPH_IO: usize = 16;

/// The sections, in header order.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum Section {
    /// Tensor records.
    Tensors = 0,
    /// Node records.
    Nodes = 1,
    /// `u16` tensor ids of node inputs and outputs.
    NodeIo = 2,
    /// `u16` tensor ids of the graph inputs, then the graph outputs.
    GraphIo = 3,
    /// Op parameters.
    Params = 4,
    /// Constant tensor data.
    Constants = 5,
    /// UTF-8 tensor names.
    Names = 6,
}

/// Number of sections.
pub const SECTIONS: usize = 7;

/// The parsed header.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Header {
    /// Minor version.
    pub version_minor: u16,
    /// Total bytes.
    pub file_len: usize,
    /// Stored CRC-32 of bytes `16..file_len`.
    pub crc32: u32,
    /// Arena bytes the memory plan needs.
    pub arena_bytes: usize,
    /// Arena offset of the shared kernel scratch.
    pub scratch_offset: usize,
    /// Its size.
    pub scratch_bytes: usize,
    /// Tensor records.
    pub tensor_count: usize,
    /// Node records.
    pub node_count: usize,
    /// Graph inputs.
    pub input_count: usize,
    /// Graph outputs.
    pub output_count: usize,
    /// `(offset, len)` of each section, in bytes from the file start.
    pub sections: [(usize, usize); SECTIONS],
}

#[inline]
pub(crate) fn u16_at(b: &[u8], at: usize) -> u16 {
    // `first_chunk` gives a `[u8; 2]`: no index the optimizer has to prove.
    b.get(at..)
        .and_then(|s| s.first_chunk::<2>())
        .map_or(0, |s| u16::from_le_bytes(*s))
}

#[inline]
pub(crate) fn u32_at(b: &[u8], at: usize) -> u32 {
    b.get(at..)
        .and_then(|s| s.first_chunk::<4>())
        .map_or(0, |s| u32::from_le_bytes(*s))
}

/// CRC-32 (IEEE 802.3: reflected polynomial 0xEDB88320, initial value and final xor all ones,
/// the zlib / PNG / Ethernet CRC), table-driven; the table is built at compile time.
pub fn crc32(bytes: &[u8]) -> u32 {
    const TABLE: [u32; 256] = {
        let mut t = [0u32; 256];
        let mut i = 0;
        while i < 256 {
            let mut c = i as u32;
            let mut k = 0;
            while k < 8 {
                c = if c & 1 != 0 {
                    0xEDB8_8320 ^ (c >> 1)
                } else {
                    c >> 1
                };
                k += 1;
            }
            t[i] = c;
            i += 1;
        }
        t
    };
    let mut c = !0u32;
    for &b in bytes {
        c = TABLE[((c ^ b as u32) & 0xff) as usize] ^ (c >> 8);
    }
    !c
}

impl Header {
    /// Reads and checks the header: magic, version, length, CRC, section bounds, alignment,
    /// record counts against section lengths, and that no two sections overlap.
    pub fn parse(bytes: &[u8]) -> Result<Header, ModelError> {
        if bytes.len() < HEADER_BYTES {
            return Err(ModelError::Truncated {
                needed: HEADER_BYTES,
                actual: bytes.len(),
            });
        }
        if bytes[..4] != MAGIC {
            return Err(ModelError::BadMagic);
        }
        let major = u16_at(bytes, 4);
        let minor = u16_at(bytes, 6);
        if major != VERSION_MAJOR || minor > VERSION_MINOR {
            return Err(ModelError::UnsupportedVersion { major, minor });
        }
        let file_len = u32_at(bytes, 8) as usize;
        if file_len > bytes.len() {
            return Err(ModelError::Truncated {
                needed: file_len,
                actual: bytes.len(),
            });
        }
        if file_len < HEADER_BYTES {
            return Err(ModelError::Header);
        }
        let stored = u32_at(bytes, 12);
        let computed = crc32(&bytes[16..file_len]);
        if stored != computed {
            return Err(ModelError::Checksum { stored, computed });
        }
        let mut sections = [(0usize, 0usize); SECTIONS];
        for (i, s) in sections.iter_mut().enumerate() {
            let off = u32_at(bytes, 40 + 8 * i) as usize;
            let len = u32_at(bytes, 44 + 8 * i) as usize;
            let in_bounds =
                off >= HEADER_BYTES && off.checked_add(len).is_some_and(|e| e <= file_len);
            if !in_bounds || !off.is_multiple_of(ALIGN) {
                return Err(ModelError::Section { section: i as u8 });
            }
            *s = (off, len);
        }
        for i in 0..SECTIONS {
            for j in i + 1..SECTIONS {
                let (a, la) = sections[i];
                let (b, lb) = sections[j];
                if la > 0 && lb > 0 && a < b + lb && b < a + la {
                    return Err(ModelError::Section { section: j as u8 });
                }
            }
        }
        let h = Header {
            version_minor: minor,
            file_len,
            crc32: stored,
            arena_bytes: u32_at(bytes, 16) as usize,
            scratch_offset: u32_at(bytes, 20) as usize,
            scratch_bytes: u32_at(bytes, 24) as usize,
            tensor_count: u16_at(bytes, 28) as usize,
            node_count: u16_at(bytes, 30) as usize,
            input_count: u16_at(bytes, 32) as usize,
            output_count: u16_at(bytes, 34) as usize,
            sections,
        };
        if u32_at(bytes, 36) != 0 {
            return Err(ModelError::Header);
        }
        let counts_ok = h.tensor_count <= MAX_TENSORS
            && h.node_count <= MAX_NODES
            && (1..=MAX_GRAPH_IO).contains(&h.input_count)
            && (1..=MAX_GRAPH_IO).contains(&h.output_count);
        if !counts_ok {
            return Err(ModelError::Header);
        }
        let expect = [
            (Section::Tensors, h.tensor_count * TENSOR_BYTES),
            (Section::Nodes, h.node_count * NODE_BYTES),
            (Section::GraphIo, 2 * (h.input_count + h.output_count)),
        ];
        for (s, len) in expect {
            if h.sections[s as usize].1 != len {
                return Err(ModelError::Section { section: s as u8 });
            }
        }
        if !h.sections[Section::NodeIo as usize].1.is_multiple_of(2) {
            return Err(ModelError::Section {
                section: Section::NodeIo as u8,
            });
        }
        let scratch_ok = h.arena_bytes.is_multiple_of(ALIGN)
            && h.scratch_offset.is_multiple_of(ALIGN)
            && h.scratch_offset
                .checked_add(h.scratch_bytes)
                .is_some_and(|e| e <= h.arena_bytes);
        if !scratch_ok {
            return Err(ModelError::Header);
        }
        Ok(h)
    }
}

/// Element type of a tensor.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DType {
    /// int8.
    I8,
    /// uint8.
    U8,
    /// int16.
    I16,
    /// int32.
    I32,
    /// int64 (constants only: LayerNorm's β terms).
    I64,
}

impl DType {
    /// Bytes per element.
    pub const fn size(self) -> usize {
        match self {
            DType::I8 | DType::U8 => 1,
            DType::I16 => 2,
            DType::I32 => 4,
            DType::I64 => 8,
        }
    }
    fn from_code(c: u8) -> Option<DType> {
        Some(match c {
            1 => DType::I8,
            2 => DType::U8,
            3 => DType::I16,
            4 => DType::I32,
            5 => DType::I64,
            _ => return None,
        })
    }
    /// The file's code.
    pub const fn code(self) -> u8 {
        match self {
            DType::I8 => 1,
            DType::U8 => 2,
            DType::I16 => 3,
            DType::I32 => 4,
            DType::I64 => 5,
        }
    }
}

/// Where a tensor's bytes live.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Storage {
    /// In the caller's arena at `offset`.
    Arena,
    /// In the constants section at `offset` (relative to the section).
    Constant,
}

/// Quantization of a tensor.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Quant {
    /// Raw integers (biases, multipliers, tables).
    None,
    /// `real = scale·(q − zero_point)`.
    PerTensor {
        /// Scale.
        scale: f32,
        /// Zero point.
        zero_point: i32,
    },
    /// Symmetric per channel along `axis`; `scales` is the constants offset of `dims[axis]` f32.
    PerChannel {
        /// Channel axis.
        axis: usize,
        /// Constants-section offset of the f32 scales.
        scales: usize,
    },
}

/// One decoded tensor record.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TensorInfo {
    /// Element type.
    pub dtype: DType,
    /// Rank, 1..=4.
    pub rank: usize,
    /// Dimensions (unused trailing entries are 1).
    pub dims: [usize; 4],
    /// Where the bytes live.
    pub storage: Storage,
    /// Byte offset (arena, or constants section).
    pub offset: usize,
    /// Byte length (`elements · size`).
    pub bytes: usize,
    /// Quantization.
    pub quant: Quant,
    /// Name: `(offset, len)` in the names section.
    pub name: (usize, usize),
    /// Arena tensors: the plan's live interval in steps (0 = the graph inputs are written,
    /// `n + 1` = node `n` runs): written at `live.0`, needed up to `live.1` inclusive.
    pub live: (usize, usize),
}

impl TensorInfo {
    /// Element count.
    pub fn elements(&self) -> usize {
        // The rank is 1..=4 after decoding; `min` lets the compiler see it.
        self.dims[..self.rank.min(4)].iter().product()
    }

    /// The innermost dimension (the rank is 1..=4 after decoding; the clamp lets the compiler
    /// see the index is in bounds).
    pub fn last_dim(&self) -> usize {
        self.dims[self.rank.clamp(1, 4) - 1]
    }

    /// The dims as NHWC, padding a lower rank with leading 1s.
    pub fn shape4(&self) -> crate::Shape4 {
        let mut d = [1usize; 4];
        let r = self.rank.min(4);
        d[4 - r..].copy_from_slice(&self.dims[..r]);
        crate::Shape4::new(d[0], d[1], d[2], d[3])
    }

    /// Per-tensor `(scale, zero point)`, if that is the quantization.
    pub fn per_tensor(&self) -> Option<(f32, i32)> {
        match self.quant {
            Quant::PerTensor { scale, zero_point } => Some((scale, zero_point)),
            _ => None,
        }
    }

    /// Decodes record `index` of the tensor section and checks it on its own (type, rank,
    /// dims, size, alignment, the bounds of constant data and of the quantization).
    pub(crate) fn decode(rec: &[u8], index: usize, h: &Header) -> Result<TensorInfo, ModelError> {
        let fault = |fault| ModelError::Tensor {
            tensor: index as u16,
            fault,
        };
        let dtype = DType::from_code(rec[0]).ok_or(fault(Fault::DType))?;
        let rank = rec[1] as usize;
        if !(1..=4).contains(&rank) {
            return Err(fault(Fault::Rank));
        }
        let storage = match rec[2] {
            0 => Storage::Arena,
            1 => Storage::Constant,
            _ => return Err(fault(Fault::Storage)),
        };
        let mut dims = [1usize; 4];
        let mut elements = 1usize;
        for (k, d) in dims.iter_mut().enumerate() {
            let v = u32_at(rec, 4 + 4 * k) as usize;
            if k < rank {
                if v == 0 {
                    return Err(fault(Fault::Shape));
                }
                *d = v;
                elements = elements.checked_mul(v).ok_or(fault(Fault::Size))?;
            } else if v != 1 {
                return Err(fault(Fault::Shape));
            }
        }
        let offset = u32_at(rec, 20) as usize;
        let bytes = u32_at(rec, 24) as usize;
        if elements.checked_mul(dtype.size()) != Some(bytes) || bytes > i32::MAX as usize {
            return Err(fault(Fault::Size));
        }
        if !offset.is_multiple_of(ALIGN) {
            return Err(fault(Fault::Alignment));
        }
        let end = offset.checked_add(bytes).ok_or(fault(Fault::Bounds))?;
        let (consts_len, names_len) = (
            h.sections[Section::Constants as usize].1,
            h.sections[Section::Names as usize].1,
        );
        let limit = match storage {
            Storage::Arena => h.arena_bytes,
            Storage::Constant => consts_len,
        };
        if end > limit {
            return Err(fault(Fault::Bounds));
        }
        let scale = f32::from_bits(u32_at(rec, 28));
        let zero_point = u32_at(rec, 32) as i32;
        let quant = match rec[3] {
            0 => Quant::None,
            1 => {
                let zp_ok = match dtype {
                    DType::I8 => (-128..=127).contains(&zero_point),
                    DType::U8 => (0..=255).contains(&zero_point),
                    DType::I16 => (-32768..=32767).contains(&zero_point),
                    DType::I32 | DType::I64 => zero_point == 0,
                };
                if !(scale.is_finite() && scale > 0.0 && zp_ok) {
                    return Err(fault(Fault::Quant));
                }
                Quant::PerTensor { scale, zero_point }
            }
            2 => {
                let axis = rec[40] as usize;
                let scales = u32_at(rec, 36) as usize;
                let ok = axis < rank
                    && scales.is_multiple_of(4)
                    && scales
                        .checked_add(4 * dims[axis])
                        .is_some_and(|e| e <= consts_len);
                if !ok {
                    return Err(fault(Fault::Quant));
                }
                Quant::PerChannel { axis, scales }
            }
            _ => return Err(fault(Fault::Quant)),
        };
        let name = (u32_at(rec, 44) as usize, u16_at(rec, 42) as usize);
        if name.0.checked_add(name.1).is_none_or(|e| e > names_len) {
            return Err(fault(Fault::Bounds));
        }
        let live = (u16_at(rec, 48) as usize, u16_at(rec, 50) as usize);
        if rec[41] != 0 || rec[52..TENSOR_BYTES].iter().any(|&b| b != 0) || live.0 > live.1 {
            return Err(fault(Fault::Params));
        }
        Ok(TensorInfo {
            dtype,
            rank,
            dims,
            storage,
            offset,
            bytes,
            quant,
            name,
            live,
        })
    }
}

/// One decoded node record.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct NodeInfo {
    /// Op code (see [`super::ops::Op`]).
    pub op: u16,
    /// Inputs.
    pub inputs: usize,
    /// Outputs.
    pub outputs: usize,
    /// First tensor id in the node-io section (in `u16` units).
    pub io_start: usize,
    /// Offset of the op's parameters in the params section (their length is the op's).
    pub params_offset: usize,
}

impl NodeInfo {
    pub(crate) fn decode(rec: &[u8], index: usize, h: &Header) -> Result<NodeInfo, ModelError> {
        let fault = |fault| ModelError::Node {
            node: index as u16,
            fault,
        };
        let n = NodeInfo {
            op: u16_at(rec, 0),
            inputs: rec[4] as usize,
            outputs: rec[5] as usize,
            io_start: u32_at(rec, 8) as usize,
            params_offset: u32_at(rec, 12) as usize,
        };
        if u16_at(rec, 2) != 0 || rec[6] != 0 || rec[7] != 0 {
            return Err(fault(Fault::Params));
        }
        let io_len = h.sections[Section::NodeIo as usize].1 / 2;
        if n.io_start
            .checked_add(n.inputs + n.outputs)
            .is_none_or(|e| e > io_len)
        {
            return Err(fault(Fault::Bounds));
        }
        Ok(n)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc32_is_the_ieee_one() {
        assert_eq!(crc32(b"123456789"), 0xCBF4_3926);
        assert_eq!(crc32(b""), 0);
    }

    #[test]
    fn header_rejects_short_and_foreign_files() {
        assert_eq!(
            Header::parse(&[0u8; 10]),
            Err(ModelError::Truncated {
                needed: HEADER_BYTES,
                actual: 10
            })
        );
        assert_eq!(Header::parse(&[0u8; 200]), Err(ModelError::BadMagic));
    }
}
