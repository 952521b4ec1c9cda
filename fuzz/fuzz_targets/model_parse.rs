//! `.xam` parse + interpreter creation + invoke. The first byte chooses whether the CRC is
//! repaired before parsing, so mutations reach the validation behind the checksum (bit 0), and
//! whether the arena also holds the persistent exponential tables, invoked twice so that the
//! second reads what the first wrote (bit 1).
#![no_main]
use libfuzzer_sys::fuzz_target;
use xalign_cli::xam::builder::AlignedBytes;
use xalign_core::model::format::crc32;
use xalign_core::model::{Interpreter, Model};

fuzz_target!(|data: &[u8]| {
    let Some((&mode, rest)) = data.split_first() else { return };
    let mut b = rest.to_vec();
    if mode & 1 == 1 && b.len() >= 16 {
        let len = (u32::from_le_bytes([b[8], b[9], b[10], b[11]]) as usize).min(b.len());
        if len >= 16 {
            let c = crc32(&b[16..len]);
            b[12..16].copy_from_slice(&c.to_le_bytes());
        }
    }
    let owned = AlignedBytes::new(&b);
    if let Ok(m) = Model::parse(owned.as_slice()) {
        let tables = if mode & 2 == 2 { Interpreter::table_bytes(&m) } else { 0 };
        if m.arena_bytes() + tables <= 64 << 20 {
            let mut arena = AlignedBytes::zeroed(m.arena_bytes() + tables);
            let mut it = Interpreter::new(m, arena.as_mut_slice()).expect("arena sized by the model");
            it.invoke().expect("a model that parses must run");
            if tables > 0 {
                it.invoke().expect("and run again on its kept tables");
            }
        }
    }
});
