//! TensorBoard event files: scalars that `tensorboard --logdir DIR` opens. The format is
//! TFRecord (length, masked CRC-32C, bytes, masked CRC-32C) of `Event` protocol buffers;
//! the few fields needed are written by hand.

use std::fs::File;
use std::io::Write;
use std::path::Path;

fn crc32c_table() -> [u32; 256] {
    let mut t = [0u32; 256];
    for (i, slot) in t.iter_mut().enumerate() {
        let mut c = i as u32;
        for _ in 0..8 {
            c = if c & 1 != 0 {
                0x82F6_3B78 ^ (c >> 1)
            } else {
                c >> 1
            };
        }
        *slot = c;
    }
    t
}

/// CRC-32C (Castagnoli), as TFRecord uses it.
pub fn crc32c(data: &[u8]) -> u32 {
    static TABLE: std::sync::OnceLock<[u32; 256]> = std::sync::OnceLock::new();
    let t = TABLE.get_or_init(crc32c_table);
    let mut c = !0u32;
    for &b in data {
        c = t[((c ^ b as u32) & 0xFF) as usize] ^ (c >> 8);
    }
    !c
}

fn masked(data: &[u8]) -> u32 {
    let c = crc32c(data);
    (c.rotate_right(15)).wrapping_add(0xA282_EAD8)
}

fn varint(mut v: u64, out: &mut Vec<u8>) {
    while v >= 0x80 {
        out.push((v as u8) | 0x80);
        v >>= 7;
    }
    out.push(v as u8);
}

fn event(wall: f64, step: i64, body: impl FnOnce(&mut Vec<u8>)) -> Vec<u8> {
    let mut e = vec![0x09];
    e.extend_from_slice(&wall.to_le_bytes());
    e.push(0x10);
    varint(step as u64, &mut e);
    body(&mut e);
    e
}

pub struct EventWriter {
    file: File,
}

impl EventWriter {
    /// A new event file in `dir`.
    pub fn create(dir: &Path) -> std::io::Result<Self> {
        std::fs::create_dir_all(dir)?;
        let now = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap_or_default();
        let host = std::env::var("HOSTNAME").unwrap_or_else(|_| "indrive".into());
        let path = dir.join(format!("events.out.tfevents.{}.{host}", now.as_secs()));
        let mut w = EventWriter {
            file: File::create(path)?,
        };
        let ev = event(now.as_secs_f64(), 0, |e| {
            let v = b"brain.Event:2";
            e.push(0x1a);
            varint(v.len() as u64, e);
            e.extend_from_slice(v);
        });
        w.record(&ev)?;
        Ok(w)
    }

    fn record(&mut self, data: &[u8]) -> std::io::Result<()> {
        let len = (data.len() as u64).to_le_bytes();
        let mut buf = Vec::with_capacity(data.len() + 16);
        buf.extend_from_slice(&len);
        buf.extend_from_slice(&masked(&len).to_le_bytes());
        buf.extend_from_slice(data);
        buf.extend_from_slice(&masked(data).to_le_bytes());
        self.file.write_all(&buf)
    }

    /// Scalars at `step`.
    pub fn scalars<'a>(
        &mut self,
        step: i64,
        values: impl IntoIterator<Item = (&'a str, f64)>,
    ) -> std::io::Result<()> {
        let wall = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap_or_default()
            .as_secs_f64();
        let mut summary = Vec::new();
        for (tag, v) in values {
            if !v.is_finite() {
                continue;
            }
            let mut val = vec![0x0a];
            varint(tag.len() as u64, &mut val);
            val.extend_from_slice(tag.as_bytes());
            val.push(0x15);
            val.extend_from_slice(&(v as f32).to_le_bytes());
            summary.push(0x0a);
            varint(val.len() as u64, &mut summary);
            summary.extend_from_slice(&val);
        }
        let ev = event(wall, step, |e| {
            e.push(0x2a);
            varint(summary.len() as u64, e);
            e.extend_from_slice(&summary);
        });
        self.record(&ev)?;
        self.file.flush()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc32c_check_value() {
        // The standard check value of CRC-32C.
        assert_eq!(crc32c(b"123456789"), 0xE306_9283);
        assert_eq!(crc32c(b""), 0);
    }

    #[test]
    fn records_are_framed() {
        let dir = std::env::temp_dir().join(format!("indrive-tb-{}", std::process::id()));
        let mut w = EventWriter::create(&dir).unwrap();
        w.scalars(5, [("loss", 1.5)]).unwrap();
        let path = std::fs::read_dir(&dir)
            .unwrap()
            .next()
            .unwrap()
            .unwrap()
            .path();
        let bytes = std::fs::read(&path).unwrap();
        // Walk the records: each length and both CRCs check.
        let mut at = 0;
        let mut n = 0;
        while at < bytes.len() {
            let len = u64::from_le_bytes(bytes[at..at + 8].try_into().unwrap()) as usize;
            assert_eq!(
                u32::from_le_bytes(bytes[at + 8..at + 12].try_into().unwrap()),
                masked(&bytes[at..at + 8])
            );
            let data = &bytes[at + 12..at + 12 + len];
            assert_eq!(
                u32::from_le_bytes(bytes[at + 12 + len..at + 16 + len].try_into().unwrap()),
                masked(data)
            );
            at += 16 + len;
            n += 1;
        }
        assert_eq!(n, 2);
        std::fs::remove_dir_all(&dir).ok();
    }
}
