//! Minimal reader for NumPy `.npy` files (version 1/2, little-endian, C order), used to compare the
//! runtime's outputs with Python ONNX Runtime's on the same inputs.

use std::path::Path;

use crate::error::{Error, Result};
use crate::tensor::{Tensor, TensorData};

fn bad(path: &Path, expected: &str, found: impl Into<String>) -> Error {
    Error::InvalidInput {
        what: format!("npy file {}", path.display()),
        expected: expected.into(),
        found: found.into(),
    }
}

pub fn read_npy(path: &Path) -> Result<Tensor> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, "cannot read npy file", e))?;
    parse_npy(path, &bytes)
}

pub fn parse_npy(path: &Path, bytes: &[u8]) -> Result<Tensor> {
    if bytes.len() < 10 || &bytes[..6] != b"\x93NUMPY" {
        return Err(bad(path, "the NumPy magic \\x93NUMPY", "other bytes"));
    }
    let (header_len, start) = match bytes[6] {
        1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10),
        2 | 3 if bytes.len() >= 12 => (
            u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize,
            12,
        ),
        v => {
            return Err(bad(
                path,
                "format version 1, 2 or 3",
                format!("version {v}"),
            ))
        }
    };
    let header = bytes
        .get(start..start + header_len)
        .ok_or_else(|| bad(path, "a complete header", "a truncated file"))?;
    let header =
        std::str::from_utf8(header).map_err(|_| bad(path, "an ASCII header", "non-UTF-8 bytes"))?;
    let field = |key: &str| -> Option<&str> {
        let at = header.find(&format!("'{key}'"))?;
        let rest = &header[at + key.len() + 2..];
        Some(rest.trim_start().strip_prefix(':')?.trim_start())
    };
    let descr = field("descr")
        .and_then(|r| r.strip_prefix('\'')?.split('\'').next())
        .ok_or_else(|| bad(path, "a 'descr' entry", header))?;
    if field("fortran_order").is_some_and(|r| r.starts_with("True")) {
        return Err(bad(path, "C order", "Fortran order"));
    }
    let shape_text = field("shape")
        .and_then(|r| r.strip_prefix('(')?.split(')').next())
        .ok_or_else(|| bad(path, "a 'shape' entry", header))?;
    let shape: Vec<usize> = shape_text
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| s.parse::<usize>())
        .collect::<std::result::Result<_, _>>()
        .map_err(|_| bad(path, "integer dimensions", shape_text))?;
    // Checked: a wrapped product would accept a huge shape over a few (or no) data bytes.
    let too_big = || bad(path, "a shape whose byte size fits in memory", shape_text);
    let count = shape
        .iter()
        .try_fold(1usize, |acc, &d| acc.checked_mul(d))
        .ok_or_else(too_big)?;
    let body = &bytes[start + header_len..];
    let take = |size: usize| -> Result<&[u8]> {
        let needed = count.checked_mul(size).ok_or_else(too_big)?;
        body.get(..needed).ok_or_else(|| {
            bad(
                path,
                &format!("{needed} data bytes"),
                format!("{}", body.len()),
            )
        })
    };
    let data = match descr {
        "<f4" => TensorData::F32(
            take(4)?
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
                .collect(),
        ),
        "<i8" => TensorData::I64(
            take(8)?
                .chunks_exact(8)
                .map(|c| i64::from_le_bytes(c.try_into().unwrap()))
                .collect(),
        ),
        "<i4" => TensorData::I32(
            take(4)?
                .chunks_exact(4)
                .map(|c| i32::from_le_bytes(c.try_into().unwrap()))
                .collect(),
        ),
        "|u1" => TensorData::U8(take(1)?.to_vec()),
        "|b1" => TensorData::Bool(take(1)?.iter().map(|b| *b != 0).collect()),
        other => return Err(bad(path, "dtype <f4, <i8, <i4, |u1 or |b1", other)),
    };
    Ok(Tensor { shape, data })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn npy(descr: &str, shape: &str, body: &[u8]) -> Vec<u8> {
        let mut header =
            format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {shape}, }}");
        while (10 + header.len() + 1) % 64 != 0 {
            header.push(' ');
        }
        header.push('\n');
        let mut out = b"\x93NUMPY\x01\x00".to_vec();
        out.extend_from_slice(&(header.len() as u16).to_le_bytes());
        out.extend_from_slice(header.as_bytes());
        out.extend_from_slice(body);
        out
    }

    #[test]
    fn reads_float_and_int_arrays() {
        let body: Vec<u8> = [1.5f32, -2.0, 0.25, 8.0]
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        let a = parse_npy(Path::new("a.npy"), &npy("<f4", "(2, 2)", &body)).unwrap();
        assert_eq!(a.shape, vec![2, 2]);
        assert_eq!(a.data, TensorData::F32(vec![1.5, -2.0, 0.25, 8.0]));
        let body: Vec<u8> = [7i64, -3].iter().flat_map(|v| v.to_le_bytes()).collect();
        let a = parse_npy(Path::new("b.npy"), &npy("<i8", "(2,)", &body)).unwrap();
        assert_eq!(a.shape, vec![2]);
        assert_eq!(a.data, TensorData::I64(vec![7, -3]));
    }

    /// Found by the npy fuzz target (tests/fuzz/regressions/npy/): the element count and byte
    /// size were unchecked products, so a huge shape wrapped to a small count and was accepted.
    #[test]
    fn rejects_shapes_whose_size_overflows() {
        for (descr, shape) in [
            ("|u1", "(4294967296, 4294967296)"),
            ("<i8", "(6148914691236517205, 3)"),
            ("<f4", "(4611686018427387904,)"),
        ] {
            let err = parse_npy(Path::new("d.npy"), &npy(descr, shape, &[])).unwrap_err();
            let text = err.to_string();
            assert!(
                text.contains("d.npy") && text.contains("fits in memory"),
                "{descr} {shape}: {text}"
            );
        }
    }

    #[test]
    fn rejects_truncated_data_naming_the_file() {
        let err = parse_npy(Path::new("c.npy"), &npy("<f4", "(3,)", &[0; 8])).unwrap_err();
        let text = err.to_string();
        assert!(
            text.contains("c.npy") && text.contains("12 data bytes"),
            "{text}"
        );
    }
}
