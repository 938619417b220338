//! NumPy `.npy` arrays and `.npz` archives (a zip of `.npy` members), written and read
//! without compression.
//!
//! Writing: each array is a little-endian `.npy` version 1.0 file (C order) stored
//! uncompressed ("stored", method 0) in a plain zip; `numpy.load` opens it as usual. Archives
//! and members are limited to 4 GiB (no zip64). Reading accepts what the writer writes and
//! also what `numpy.savez` writes (stored members, `.npy` versions 1–3, little-endian `f4`,
//! `f8`, `i4`, `u4`, `u1`, C order); compressed members (`numpy.savez_compressed`) are
//! refused with a message.

use crate::error::{Error, Result};
use crate::fsutil;
use std::io::Write;
use std::path::Path;

/// The element data of an array.
#[derive(Clone, Debug, PartialEq)]
pub enum NpyData {
    F32(Vec<f32>),
    F64(Vec<f64>),
    I32(Vec<i32>),
    U32(Vec<u32>),
    U8(Vec<u8>),
}

impl NpyData {
    fn len(&self) -> usize {
        match self {
            NpyData::F32(v) => v.len(),
            NpyData::F64(v) => v.len(),
            NpyData::I32(v) => v.len(),
            NpyData::U32(v) => v.len(),
            NpyData::U8(v) => v.len(),
        }
    }
    fn descr(&self) -> &'static str {
        match self {
            NpyData::F32(_) => "<f4",
            NpyData::F64(_) => "<f8",
            NpyData::I32(_) => "<i4",
            NpyData::U32(_) => "<u4",
            NpyData::U8(_) => "|u1",
        }
    }
    fn bytes(&self) -> Vec<u8> {
        match self {
            NpyData::F32(v) => v.iter().flat_map(|x| x.to_le_bytes()).collect(),
            NpyData::F64(v) => v.iter().flat_map(|x| x.to_le_bytes()).collect(),
            NpyData::I32(v) => v.iter().flat_map(|x| x.to_le_bytes()).collect(),
            NpyData::U32(v) => v.iter().flat_map(|x| x.to_le_bytes()).collect(),
            NpyData::U8(v) => v.clone(),
        }
    }
}

/// An n-dimensional array in C (row-major) order.
#[derive(Clone, Debug, PartialEq)]
pub struct NpyArray {
    pub shape: Vec<usize>,
    pub data: NpyData,
}

impl NpyArray {
    /// An array of `shape` holding `data`; the element count must match the shape.
    pub fn new(shape: &[usize], data: NpyData) -> Result<NpyArray> {
        let n: usize = shape.iter().product();
        if n != data.len() {
            return Err(Error::invalid(format!(
                "array of shape {shape:?} needs {n} elements, got {}",
                data.len()
            )));
        }
        Ok(NpyArray {
            shape: shape.to_vec(),
            data,
        })
    }

    /// The elements as f32 (f64 and integers are converted); `None` for `u8` data.
    pub fn to_f32(&self) -> Option<Vec<f32>> {
        match &self.data {
            NpyData::F32(v) => Some(v.clone()),
            NpyData::F64(v) => Some(v.iter().map(|&x| x as f32).collect()),
            NpyData::I32(v) => Some(v.iter().map(|&x| x as f32).collect()),
            NpyData::U32(v) => Some(v.iter().map(|&x| x as f32).collect()),
            NpyData::U8(_) => None,
        }
    }

    /// The elements as u32 indices (from i32 or u32 data, all non-negative).
    pub fn to_u32(&self) -> Option<Vec<u32>> {
        match &self.data {
            NpyData::U32(v) => Some(v.clone()),
            NpyData::I32(v) => v.iter().map(|&x| u32::try_from(x).ok()).collect(),
            _ => None,
        }
    }

    /// The `.npy` encoding of the array (version 1.0 header, padded to 64 bytes).
    pub fn to_npy_bytes(&self) -> Vec<u8> {
        let shape = match self.shape.len() {
            1 => format!("({},)", self.shape[0]),
            _ => format!(
                "({})",
                self.shape
                    .iter()
                    .map(|d| d.to_string())
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
        };
        let mut header = format!(
            "{{'descr': '{}', 'fortran_order': False, 'shape': {shape}, }}",
            self.data.descr()
        );
        // magic (6) + version (2) + header length (2) + header + '\n', a multiple of 64
        let unpadded = 10 + header.len() + 1;
        header.push_str(&" ".repeat((64 - unpadded % 64) % 64));
        header.push('\n');
        let mut out = Vec::with_capacity(10 + header.len() + self.data.len() * 4);
        out.extend_from_slice(b"\x93NUMPY\x01\x00");
        out.extend_from_slice(&(header.len() as u16).to_le_bytes());
        out.extend_from_slice(header.as_bytes());
        out.extend_from_slice(&self.data.bytes());
        out
    }

    /// Parses a `.npy` file held in memory.
    pub fn from_npy_bytes(b: &[u8]) -> std::result::Result<NpyArray, String> {
        if b.len() < 10 || &b[..6] != b"\x93NUMPY" {
            return Err("not a .npy array (bad magic)".into());
        }
        let (hlen, start) = match b[6] {
            1 => (u16::from_le_bytes([b[8], b[9]]) as usize, 10),
            2 | 3 if b.len() >= 12 => (u32::from_le_bytes([b[8], b[9], b[10], b[11]]) as usize, 12),
            v => return Err(format!(".npy version {v} is not supported")),
        };
        let header = b.get(start..start + hlen).ok_or("truncated .npy header")?;
        let header = std::str::from_utf8(header).map_err(|_| "non-UTF-8 .npy header")?;
        let descr = dict_value(header, "descr").ok_or("the .npy header has no 'descr'")?;
        let descr = descr.trim_matches(|c| c == '\'' || c == '"');
        let fortran = dict_value(header, "fortran_order").ok_or("no 'fortran_order'")?;
        if fortran.trim() != "False" {
            return Err("Fortran-order arrays are not supported".into());
        }
        let shape_s = dict_value(header, "shape").ok_or("the .npy header has no 'shape'")?;
        let shape: Vec<usize> = shape_s
            .trim_matches(|c| c == '(' || c == ')')
            .split(',')
            .map(str::trim)
            .filter(|s| !s.is_empty())
            .map(|s| {
                s.parse::<usize>()
                    .map_err(|_| format!("bad shape {shape_s}"))
            })
            .collect::<std::result::Result<_, _>>()?;
        let n = shape
            .iter()
            .try_fold(1usize, |a, &d| a.checked_mul(d))
            .ok_or("shape too large")?;
        let body = &b[start + hlen..];
        let size = match descr {
            "<f4" | "<i4" | "<u4" => 4,
            "<f8" => 8,
            "|u1" | "<u1" | "u1" => 1,
            d => {
                return Err(format!(
                    "dtype {d} is not supported (need <f4, <f8, <i4, <u4, |u1)"
                ))
            }
        };
        let bytes = n.checked_mul(size).ok_or("shape too large")?;
        if body.len() < bytes {
            return Err(format!(
                "array of shape {shape:?} needs {bytes} bytes, the file holds {}",
                body.len()
            ));
        }
        let body = &body[..bytes];
        let w4 = |c: &[u8]| [c[0], c[1], c[2], c[3]];
        let data = match descr {
            "<f4" => NpyData::F32(
                body.chunks_exact(4)
                    .map(|c| f32::from_le_bytes(w4(c)))
                    .collect(),
            ),
            "<i4" => NpyData::I32(
                body.chunks_exact(4)
                    .map(|c| i32::from_le_bytes(w4(c)))
                    .collect(),
            ),
            "<u4" => NpyData::U32(
                body.chunks_exact(4)
                    .map(|c| u32::from_le_bytes(w4(c)))
                    .collect(),
            ),
            "<f8" => NpyData::F64(
                body.chunks_exact(8)
                    .map(|c| f64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]))
                    .collect(),
            ),
            _ => NpyData::U8(body.to_vec()),
        };
        Ok(NpyArray { shape, data })
    }
}

/// The text of `key`'s value in a Python dict literal as `.npy` headers write it.
fn dict_value<'a>(header: &'a str, key: &str) -> Option<&'a str> {
    let k1 = format!("'{key}'");
    let k2 = format!("\"{key}\"");
    let at = header.find(&k1).or_else(|| header.find(&k2))? + k1.len();
    let rest = header[at..].trim_start().strip_prefix(':')?.trim_start();
    if rest.starts_with('(') {
        let end = rest.find(')')?;
        return Some(&rest[..=end]);
    }
    let end = rest.find([',', '}']).unwrap_or(rest.len());
    Some(rest[..end].trim())
}

/// Writes one array as a `.npy` file, atomically.
pub fn write_npy(path: &Path, array: &NpyArray) -> Result<()> {
    fsutil::write_bytes_atomic(path, &array.to_npy_bytes())
}

/// Reads a `.npy` file.
pub fn read_npy(path: &Path) -> Result<NpyArray> {
    let b = fsutil::read(path)?;
    NpyArray::from_npy_bytes(&b).map_err(|m| Error::format(path, m))
}

/// CRC-32 (IEEE 802.3, reflected, as zip uses).
fn crc32(bytes: &[u8]) -> u32 {
    static TABLE: std::sync::OnceLock<[u32; 256]> = std::sync::OnceLock::new();
    let table = TABLE.get_or_init(|| {
        let mut t = [0u32; 256];
        for (i, e) in t.iter_mut().enumerate() {
            let mut c = i as u32;
            for _ in 0..8 {
                c = if c & 1 != 0 {
                    0xEDB8_8320 ^ (c >> 1)
                } else {
                    c >> 1
                };
            }
            *e = c;
        }
        t
    });
    let mut c = 0xFFFF_FFFFu32;
    for &b in bytes {
        c = table[((c ^ b as u32) & 0xFF) as usize] ^ (c >> 8);
    }
    c ^ 0xFFFF_FFFF
}

/// Writes named arrays as an `.npz` archive (member `NAME.npy` per array, in the given
/// order), atomically.
pub fn write_npz(path: &Path, arrays: &[(&str, &NpyArray)]) -> Result<()> {
    let mut central: Vec<u8> = Vec::new();
    let mut offset: u64 = 0;
    let too_big = || Error::format(path, "archive would exceed 4 GiB (zip64 is not written)");
    // DOS date 1980-01-01 00:00, so the bytes do not depend on the clock
    let (dos_time, dos_date) = (0u16, (1u16 << 5) | 1);
    fsutil::write_atomic(path, |w| {
        let io = |e| Error::io(path, e);
        for (name, array) in arrays {
            let member = format!("{name}.npy");
            let data = array.to_npy_bytes();
            let size = u32::try_from(data.len()).map_err(|_| too_big())?;
            let off = u32::try_from(offset).map_err(|_| too_big())?;
            let crc = crc32(&data);
            let mut local = Vec::with_capacity(30 + member.len());
            local.extend_from_slice(&0x0403_4b50u32.to_le_bytes());
            local.extend_from_slice(&20u16.to_le_bytes()); // version needed
            local.extend_from_slice(&0u16.to_le_bytes()); // flags
            local.extend_from_slice(&0u16.to_le_bytes()); // stored
            local.extend_from_slice(&dos_time.to_le_bytes());
            local.extend_from_slice(&dos_date.to_le_bytes());
            local.extend_from_slice(&crc.to_le_bytes());
            local.extend_from_slice(&size.to_le_bytes());
            local.extend_from_slice(&size.to_le_bytes());
            local.extend_from_slice(&(member.len() as u16).to_le_bytes());
            local.extend_from_slice(&0u16.to_le_bytes()); // extra length
            local.extend_from_slice(member.as_bytes());
            w.write_all(&local).map_err(io)?;
            w.write_all(&data).map_err(io)?;

            central.extend_from_slice(&0x0201_4b50u32.to_le_bytes());
            central.extend_from_slice(&20u16.to_le_bytes()); // version made by
            central.extend_from_slice(&20u16.to_le_bytes()); // version needed
            central.extend_from_slice(&0u16.to_le_bytes());
            central.extend_from_slice(&0u16.to_le_bytes());
            central.extend_from_slice(&dos_time.to_le_bytes());
            central.extend_from_slice(&dos_date.to_le_bytes());
            central.extend_from_slice(&crc.to_le_bytes());
            central.extend_from_slice(&size.to_le_bytes());
            central.extend_from_slice(&size.to_le_bytes());
            central.extend_from_slice(&(member.len() as u16).to_le_bytes());
            central.extend_from_slice(&[0u8; 8]); // extra, comment, disk, internal attrs
            central.extend_from_slice(&0u32.to_le_bytes()); // external attrs
            central.extend_from_slice(&off.to_le_bytes());
            central.extend_from_slice(member.as_bytes());
            offset += (local.len() + data.len()) as u64;
        }
        let cd_off = u32::try_from(offset).map_err(|_| too_big())?;
        let n = u16::try_from(arrays.len()).map_err(|_| Error::format(path, "too many arrays"))?;
        let mut end = Vec::with_capacity(22);
        end.extend_from_slice(&0x0605_4b50u32.to_le_bytes());
        end.extend_from_slice(&[0u8; 4]); // disk numbers
        end.extend_from_slice(&n.to_le_bytes());
        end.extend_from_slice(&n.to_le_bytes());
        end.extend_from_slice(&(central.len() as u32).to_le_bytes());
        end.extend_from_slice(&cd_off.to_le_bytes());
        end.extend_from_slice(&0u16.to_le_bytes()); // comment length
        w.write_all(&central).map_err(io)?;
        w.write_all(&end).map_err(io)
    })
}

/// Reads every array of an `.npz` archive, in archive order, named without `.npy`.
pub fn read_npz(path: &Path) -> Result<Vec<(String, NpyArray)>> {
    let b = fsutil::read(path)?;
    parse_npz(&b).map_err(|m| Error::format(path, m))
}

pub(crate) fn parse_npz(b: &[u8]) -> std::result::Result<Vec<(String, NpyArray)>, String> {
    let u16_at = |o: usize| -> std::result::Result<usize, String> {
        b.get(o..o + 2)
            .map(|s| u16::from_le_bytes([s[0], s[1]]) as usize)
            .ok_or_else(|| "truncated zip archive".to_string())
    };
    let u32_at = |o: usize| -> std::result::Result<usize, String> {
        b.get(o..o + 4)
            .map(|s| u32::from_le_bytes([s[0], s[1], s[2], s[3]]) as usize)
            .ok_or_else(|| "truncated zip archive".to_string())
    };
    if b.len() < 22 {
        return Err("not an .npz (zip) archive: too short".into());
    }
    // the end-of-central-directory record, searched backwards over a possible comment
    let lowest = b.len().saturating_sub(22 + 65535);
    let eocd = (lowest..=b.len() - 22)
        .rev()
        .find(|&o| b[o..o + 4] == 0x0605_4b50u32.to_le_bytes())
        .ok_or("not an .npz (zip) archive: no end-of-central-directory record")?;
    let count = u16_at(eocd + 10)?;
    let mut at = u32_at(eocd + 16)?;
    let mut out = Vec::with_capacity(count);
    for _ in 0..count {
        if u32_at(at)? != 0x0201_4b50 {
            return Err("corrupt zip central directory".into());
        }
        let method = u16_at(at + 10)?;
        let crc = u32_at(at + 16)? as u32;
        let csize = u32_at(at + 20)?;
        let name_len = u16_at(at + 28)?;
        let extra_len = u16_at(at + 30)?;
        let comment_len = u16_at(at + 32)?;
        let local = u32_at(at + 42)?;
        let name = b
            .get(at + 46..at + 46 + name_len)
            .ok_or("truncated zip central directory")?;
        let name = String::from_utf8_lossy(name).into_owned();
        at += 46 + name_len + extra_len + comment_len;
        if method != 0 {
            return Err(format!(
                "member {name} is compressed (method {method}); only stored members are read (numpy.savez, not savez_compressed)"
            ));
        }
        if u32_at(local)? != 0x0403_4b50 {
            return Err(format!("member {name}: corrupt local header"));
        }
        let start = local + 30 + u16_at(local + 26)? + u16_at(local + 28)?;
        let data = b
            .get(start..start + csize)
            .ok_or_else(|| format!("member {name} is truncated"))?;
        if crc32(data) != crc {
            return Err(format!("member {name}: CRC mismatch (corrupt archive)"));
        }
        let array = NpyArray::from_npy_bytes(data).map_err(|m| format!("member {name}: {m}"))?;
        let key = name.strip_suffix(".npy").unwrap_or(&name).to_string();
        out.push((key, array));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc32_known_answer() {
        assert_eq!(crc32(b"123456789"), 0xCBF4_3926);
        assert_eq!(crc32(b""), 0);
    }

    #[test]
    fn npy_header_is_aligned_and_round_trips() {
        let a = NpyArray::new(&[2, 3], NpyData::F32(vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.5])).unwrap();
        let b = a.to_npy_bytes();
        let hlen = u16::from_le_bytes([b[8], b[9]]) as usize;
        assert_eq!((10 + hlen) % 64, 0);
        assert_eq!(b[10 + hlen - 1], b'\n');
        assert!(std::str::from_utf8(&b[10..10 + hlen])
            .unwrap()
            .contains("'shape': (2, 3)"));
        assert_eq!(NpyArray::from_npy_bytes(&b).unwrap(), a);
        let one = NpyArray::new(&[3], NpyData::I32(vec![-1, 0, 7])).unwrap();
        let b = one.to_npy_bytes();
        assert!(b.windows(4).any(|w| w == b"(3,)"));
        assert_eq!(NpyArray::from_npy_bytes(&b).unwrap(), one);
    }

    #[test]
    fn npy_from_numpy_bytes() {
        // np.save of np.arange(3, dtype='<f8'), header as numpy 1.x writes it
        let mut b = b"\x93NUMPY\x01\x00v\x00".to_vec();
        let mut h = "{'descr': '<f8', 'fortran_order': False, 'shape': (3,), }".to_string();
        while !(10 + h.len() + 1).is_multiple_of(64) {
            h.push(' ');
        }
        h.push('\n');
        assert_eq!(h.len(), 0x76);
        b.extend_from_slice(h.as_bytes());
        for x in [0.0f64, 1.0, 2.0] {
            b.extend_from_slice(&x.to_le_bytes());
        }
        let a = NpyArray::from_npy_bytes(&b).unwrap();
        assert_eq!(a.shape, vec![3]);
        assert_eq!(a.data, NpyData::F64(vec![0.0, 1.0, 2.0]));
    }

    #[test]
    fn npz_round_trip_and_corruption_is_an_error() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.npz");
        let x = NpyArray::new(&[2, 2], NpyData::F64(vec![1.0, -2.0, 3.0, 4.0])).unwrap();
        let m = NpyArray::new(&[4], NpyData::U8(vec![0, 1, 1, 0])).unwrap();
        write_npz(&p, &[("x", &x), ("mask", &m)]).unwrap();
        let back = read_npz(&p).unwrap();
        assert_eq!(back.len(), 2);
        assert_eq!(back[0], ("x".to_string(), x));
        assert_eq!(back[1], ("mask".to_string(), m));
        let mut bytes = std::fs::read(&p).unwrap();
        bytes[100] ^= 0xFF; // inside the first member's data
        std::fs::write(&p, &bytes).unwrap();
        let e = read_npz(&p).unwrap_err().to_string();
        assert!(e.contains("a.npz") && e.contains("CRC"), "{e}");
        std::fs::write(&p, b"garbage").unwrap();
        assert!(read_npz(&p).is_err());
    }
}
