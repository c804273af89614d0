//! TFRecord framing of TensorBoard event files: `u64 length (LE) · masked CRC32C of the length · payload ·
//! masked CRC32C of the payload`. CRC32C is the Castagnoli polynomial (reflected 0x82F63B78); TensorFlow masks a
//! CRC as `((crc >> 15) | (crc << 17)) + 0xa282ead8`.

use std::io::{self, Write};

const CASTAGNOLI_REFLECTED: u32 = 0x82F6_3B78;

const fn crc_table() -> [u32; 256] {
    let mut table = [0u32; 256];
    let mut i = 0;
    while i < 256 {
        let mut crc = i as u32;
        let mut bit = 0;
        while bit < 8 {
            crc = if crc & 1 != 0 { (crc >> 1) ^ CASTAGNOLI_REFLECTED } else { crc >> 1 };
            bit += 1;
        }
        table[i] = crc;
        i += 1;
    }
    table
}

static TABLE: [u32; 256] = crc_table();

/// CRC-32C of `data`.
pub fn crc32c(data: &[u8]) -> u32 {
    let mut crc = !0u32;
    for &byte in data {
        crc = TABLE[((crc ^ byte as u32) & 0xff) as usize] ^ (crc >> 8);
    }
    !crc
}

/// TensorFlow's masked CRC-32C.
pub fn masked_crc32c(data: &[u8]) -> u32 {
    let crc = crc32c(data);
    crc.rotate_right(15).wrapping_add(0xa282_ead8)
}

/// Writes one framed record.
pub fn write_record(out: &mut impl Write, payload: &[u8]) -> io::Result<()> {
    let len = (payload.len() as u64).to_le_bytes();
    out.write_all(&len)?;
    out.write_all(&masked_crc32c(&len).to_le_bytes())?;
    out.write_all(payload)?;
    out.write_all(&masked_crc32c(payload).to_le_bytes())
}

/// A damaged record of an event file; `at` is the record's first byte.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum RecordError {
    /// Fewer than the 12 bytes of a record header (length and its CRC) left.
    #[error("truncated record header at byte {at}")]
    TruncatedHeader {
        /// The record's first byte.
        at: usize,
    },
    /// The length's masked CRC-32C does not match.
    #[error("bad length CRC in record {record} at byte {at}")]
    LengthCrc {
        /// The record's index in the file.
        record: usize,
        /// The record's first byte.
        at: usize,
    },
    /// Fewer payload bytes left than the length says.
    #[error("truncated payload at byte {at}")]
    TruncatedPayload {
        /// The record's first byte.
        at: usize,
    },
    /// The file ends before the payload's CRC.
    #[error("missing payload CRC at byte {at}")]
    MissingPayloadCrc {
        /// The record's first byte.
        at: usize,
    },
    /// The payload's masked CRC-32C does not match.
    #[error("bad payload CRC in record {record} at byte {at}")]
    PayloadCrc {
        /// The record's index in the file.
        record: usize,
        /// The record's first byte.
        at: usize,
    },
}

/// Splits an event file into its payloads, checking both CRCs of every record.
pub fn read_records(bytes: &[u8]) -> Result<Vec<&[u8]>, RecordError> {
    let mut records = Vec::new();
    let mut at = 0usize;
    while at < bytes.len() {
        let header = bytes.get(at..at + 12).ok_or(RecordError::TruncatedHeader { at })?;
        let len_bytes = &header[..8];
        let len = u64::from_le_bytes(len_bytes.try_into().expect("8 bytes")) as usize;
        let len_crc = u32::from_le_bytes(header[8..12].try_into().expect("4 bytes"));
        if len_crc != masked_crc32c(len_bytes) {
            return Err(RecordError::LengthCrc { record: records.len(), at });
        }
        let payload = bytes.get(at + 12..at + 12 + len).ok_or(RecordError::TruncatedPayload { at })?;
        let crc_bytes = bytes.get(at + 12 + len..at + 16 + len).ok_or(RecordError::MissingPayloadCrc { at })?;
        if u32::from_le_bytes(crc_bytes.try_into().expect("4 bytes")) != masked_crc32c(payload) {
            return Err(RecordError::PayloadCrc { record: records.len(), at });
        }
        records.push(payload);
        at += 16 + len;
    }
    Ok(records)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc32c_check_value() {
        // The standard CRC-32C check value ("123456789") and RFC 3720's 32 zero bytes.
        assert_eq!(crc32c(b"123456789"), 0xE306_9283);
        assert_eq!(crc32c(&[0u8; 32]), 0x8A91_36AA);
    }

    #[test]
    fn corrupt_payload_is_rejected() {
        let mut buf = Vec::new();
        write_record(&mut buf, b"hello").unwrap();
        assert_eq!(read_records(&buf).unwrap(), vec![b"hello".as_slice()]);
        buf[13] ^= 1;
        assert!(matches!(read_records(&buf), Err(RecordError::PayloadCrc { record: 0, at: 0 })));
        buf.truncate(10);
        assert!(read_records(&buf).is_err());
    }
}
