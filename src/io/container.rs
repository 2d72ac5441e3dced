//! The checked byte container behind tack's binary files (weights, checkpoints): a magic, a
//! version, length-prefixed sections and a CRC-32 over everything, so a truncated, damaged or
//! foreign file is recognised before any section is parsed.
//!
//! ```text
//! magic     8 bytes
//! version   u32 LE
//! count     u32 LE   number of sections
//! section   u64 LE length, then the bytes        (count times)
//! checksum  u32 LE   CRC-32 of everything before it
//! ```

/// Why bytes are not a valid container.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ContainerError {
    /// The magic is missing: another kind of file.
    #[error("not a {kind} file")]
    Foreign {
        /// What the file was expected to be.
        kind: &'static str,
    },
    /// An unknown format version.
    #[error(
        "{kind} format version {found} is not supported (this build reads version {supported})"
    )]
    Version {
        /// What the file was expected to be.
        kind: &'static str,
        /// Version in the file.
        found: u32,
        /// Version this build reads.
        supported: u32,
    },
    /// The bytes end early, or a length is impossible.
    #[error("{kind} file is truncated: {detail}")]
    Truncated {
        /// What the file was expected to be.
        kind: &'static str,
        /// Where it ends.
        detail: String,
    },
    /// Bytes follow the checksum.
    #[error("{kind} file has {extra} unexpected bytes after its end")]
    Trailing {
        /// What the file was expected to be.
        kind: &'static str,
        /// How many.
        extra: usize,
    },
    /// The checksum does not match: the file was damaged.
    #[error(
        "{kind} file is corrupt: checksum {found:08x} does not match the stored {expected:08x}"
    )]
    Checksum {
        /// What the file was expected to be.
        kind: &'static str,
        /// Stored checksum.
        expected: u32,
        /// Checksum of the bytes read.
        found: u32,
    },
}

/// The identity of one kind of container file.
#[derive(Debug, Clone, Copy)]
pub struct Format {
    /// Human name for messages ("tack weights").
    pub kind: &'static str,
    /// First 8 bytes.
    pub magic: [u8; 8],
    /// Version written and accepted.
    pub version: u32,
}

impl Format {
    /// Packs `sections` into one checked buffer.
    pub fn write(&self, sections: &[&[u8]]) -> Vec<u8> {
        let len: usize = sections.iter().map(|s| s.len() + 8).sum();
        let mut out = Vec::with_capacity(len + 20);
        out.extend_from_slice(&self.magic);
        out.extend_from_slice(&self.version.to_le_bytes());
        out.extend_from_slice(&(sections.len() as u32).to_le_bytes());
        for s in sections {
            out.extend_from_slice(&(s.len() as u64).to_le_bytes());
            out.extend_from_slice(s);
        }
        let crc = crc32fast::hash(&out);
        out.extend_from_slice(&crc.to_le_bytes());
        out
    }

    /// Checks `bytes` and returns its `expected` sections.
    pub fn read<'a>(
        &self,
        bytes: &'a [u8],
        expected: usize,
    ) -> Result<Vec<&'a [u8]>, ContainerError> {
        let kind = self.kind;
        if bytes.len() < 8 || bytes[..8] != self.magic {
            return Err(ContainerError::Foreign { kind });
        }
        let mut cursor = Cursor { bytes, at: 8, kind };
        let u32_of = |b: &[u8]| u32::from_le_bytes(b.try_into().expect("4 bytes"));
        let found = u32_of(cursor.take(4, "the version")?);
        if found != self.version {
            return Err(ContainerError::Version {
                kind,
                found,
                supported: self.version,
            });
        }
        let count = u32_of(cursor.take(4, "the section count")?) as usize;
        if count != expected {
            return Err(ContainerError::Truncated {
                kind,
                detail: format!("{count} sections where {expected} belong"),
            });
        }
        let mut sections = Vec::with_capacity(count);
        for i in 0..count {
            let len = u64::from_le_bytes(
                cursor
                    .take(8, "a section length")?
                    .try_into()
                    .expect("8 bytes"),
            );
            sections.push(cursor.take(len, &format!("section {i}"))?);
        }
        let body = cursor.at;
        let expected_crc = u32_of(cursor.take(4, "the checksum")?);
        if cursor.at != bytes.len() {
            return Err(ContainerError::Trailing {
                kind,
                extra: bytes.len() - cursor.at,
            });
        }
        let found_crc = crc32fast::hash(&bytes[..body]);
        if found_crc != expected_crc {
            return Err(ContainerError::Checksum {
                kind,
                expected: expected_crc,
                found: found_crc,
            });
        }
        Ok(sections)
    }
}

/// Reads consecutive pieces of a container, naming what ran past the end.
struct Cursor<'a> {
    bytes: &'a [u8],
    at: usize,
    kind: &'static str,
}

impl<'a> Cursor<'a> {
    fn take(&mut self, n: u64, what: &str) -> Result<&'a [u8], ContainerError> {
        let len = self.bytes.len();
        let end = usize::try_from(n)
            .ok()
            .and_then(|n| self.at.checked_add(n))
            .filter(|&end| end <= len)
            .ok_or_else(|| ContainerError::Truncated {
                kind: self.kind,
                detail: format!(
                    "{what} needs {n} bytes at offset {}, the file has {len}",
                    self.at
                ),
            })?;
        let slice = &self.bytes[self.at..end];
        self.at = end;
        Ok(slice)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const F: Format = Format {
        kind: "test",
        magic: *b"TESTFMT\n",
        version: 3,
    };

    #[test]
    fn sections_round_trip() {
        let bytes = F.write(&[b"abc", b"", b"0123456789"]);
        let s = F.read(&bytes, 3).unwrap();
        assert_eq!(s, vec![&b"abc"[..], &b""[..], &b"0123456789"[..]]);
    }

    #[test]
    fn every_kind_of_damage_is_named() {
        let bytes = F.write(&[b"header", b"payload payload"]);
        let err = |b: &[u8]| F.read(b, 2).unwrap_err().to_string();
        assert_eq!(err(b"PNG...."), "not a test file");
        for cut in [9, 15, 20, 30, bytes.len() - 1] {
            assert!(
                err(&bytes[..cut]).contains("truncated"),
                "cut at {cut}: {}",
                err(&bytes[..cut])
            );
        }
        let mut flipped = bytes.clone();
        flipped[40] ^= 1; // inside the payload
        assert!(err(&flipped).contains("checksum"));
        let mut longer = bytes.clone();
        longer.push(7);
        assert!(err(&longer).contains("unexpected bytes"));
        let mut v = bytes.clone();
        v[8] = 4;
        assert!(err(&v).contains("version 4"));
        assert!(
            F.read(&bytes, 3)
                .unwrap_err()
                .to_string()
                .contains("2 sections where 3")
        );
    }
}
