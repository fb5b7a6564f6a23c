//! `QTable::from_bytes` on any bytes, and on the same bytes with the header
//! length and the CRC-32 fixed up so the payload decoder and the schema and
//! value checks are reached. An accepted table must write a file that loads
//! back equal.
#![no_main]

use libfuzzer_sys::fuzz_target;
use sar_adapt::learn::qtable::QTable;

const HEADER: usize = 10;

fn check(b: &[u8]) {
    if let Ok(t) = QTable::from_bytes(b) {
        let out = t.to_bytes();
        let back = QTable::from_bytes(&out).expect("a written table must load");
        assert_eq!(back, t);
        // Writing is deterministic.
        assert_eq!(back.to_bytes(), out);
    }
}

fuzz_target!(|data: &[u8]| {
    check(data);
    if data.len() >= HEADER + 4 {
        let mut fixed = data.to_vec();
        let n = fixed.len() - HEADER - 4;
        fixed[6..10].copy_from_slice(&(n as u32).to_le_bytes());
        let crc = crc32fast::hash(&fixed[..HEADER + n]);
        fixed[HEADER + n..].copy_from_slice(&crc.to_le_bytes());
        check(&fixed);
    }
});
