//! A minimal Zarr v2 directory store: uncompressed, C-ordered, little-endian
//! arrays chunked along their first axis, and groups with JSON attributes —
//! the subset that Diffusion Policy's and DP3's replay buffers (read with the
//! Python `zarr` 2.x package) need, written and read back without a dependency.

use serde_json::{Value, json};
use std::fs;
use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum ZarrError {
    #[error("{path}: {error}")]
    Io { path: PathBuf, error: std::io::Error },
    #[error("{path}: {what}")]
    Format { path: PathBuf, what: String },
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> ZarrError + '_ {
    move |error| ZarrError::Io { path: path.to_owned(), error }
}

fn format(path: &Path, what: impl Into<String>) -> ZarrError {
    ZarrError::Format { path: path.to_owned(), what: what.into() }
}

/// Element types the project stores.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Dtype {
    F32,
    F64,
    I64,
}

impl Dtype {
    fn code(self) -> &'static str {
        match self {
            Dtype::F32 => "<f4",
            Dtype::F64 => "<f8",
            Dtype::I64 => "<i8",
        }
    }

    fn size(self) -> usize {
        match self {
            Dtype::F32 => 4,
            Dtype::F64 | Dtype::I64 => 8,
        }
    }

    fn parse(code: &str) -> Option<Dtype> {
        match code {
            "<f4" => Some(Dtype::F32),
            "<f8" => Some(Dtype::F64),
            "<i8" => Some(Dtype::I64),
            _ => None,
        }
    }
}

/// Values of one element type, flattened in C order.
#[derive(Debug, Clone, PartialEq)]
pub enum Data {
    F32(Vec<f32>),
    F64(Vec<f64>),
    I64(Vec<i64>),
}

impl Data {
    pub fn dtype(&self) -> Dtype {
        match self {
            Data::F32(_) => Dtype::F32,
            Data::F64(_) => Dtype::F64,
            Data::I64(_) => Dtype::I64,
        }
    }

    pub fn len(&self) -> usize {
        match self {
            Data::F32(v) => v.len(),
            Data::F64(v) => v.len(),
            Data::I64(v) => v.len(),
        }
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    fn bytes(&self, range: std::ops::Range<usize>) -> Vec<u8> {
        match self {
            Data::F32(v) => v[range].iter().flat_map(|x| x.to_le_bytes()).collect(),
            Data::F64(v) => v[range].iter().flat_map(|x| x.to_le_bytes()).collect(),
            Data::I64(v) => v[range].iter().flat_map(|x| x.to_le_bytes()).collect(),
        }
    }

    fn from_bytes(dtype: Dtype, bytes: &[u8]) -> Data {
        match dtype {
            Dtype::F32 => {
                Data::F32(bytes.chunks_exact(4).map(|b| f32::from_le_bytes(b.try_into().expect("4 bytes"))).collect())
            }
            Dtype::F64 => {
                Data::F64(bytes.chunks_exact(8).map(|b| f64::from_le_bytes(b.try_into().expect("8 bytes"))).collect())
            }
            Dtype::I64 => {
                Data::I64(bytes.chunks_exact(8).map(|b| i64::from_le_bytes(b.try_into().expect("8 bytes"))).collect())
            }
        }
    }
}

/// An array with its shape; `data.len()` is the product of `shape`.
#[derive(Debug, Clone, PartialEq)]
pub struct Array {
    pub shape: Vec<usize>,
    pub data: Data,
}

fn write_json(path: &Path, value: &Value) -> Result<(), ZarrError> {
    let text = serde_json::to_string_pretty(value).expect("JSON values serialise");
    fs::write(path, text).map_err(io(path))
}

fn read_json(path: &Path) -> Result<Value, ZarrError> {
    let text = fs::read_to_string(path).map_err(io(path))?;
    serde_json::from_str(&text).map_err(|e| format(path, format!("not valid JSON: {e}")))
}

/// Creates a group folder (with its `.zgroup`) and, if given, its attributes.
pub fn write_group(dir: &Path, attrs: Option<&Value>) -> Result<(), ZarrError> {
    fs::create_dir_all(dir).map_err(io(dir))?;
    write_json(&dir.join(".zgroup"), &json!({ "zarr_format": 2 }))?;
    if let Some(a) = attrs {
        write_json(&dir.join(".zattrs"), a)?;
    }
    Ok(())
}

/// Reads a group's attributes (an empty object when it has none).
pub fn read_attrs(dir: &Path) -> Result<Value, ZarrError> {
    let zgroup = dir.join(".zgroup");
    if !zgroup.exists() {
        return Err(format(dir, "not a Zarr v2 group (no .zgroup)"));
    }
    let path = dir.join(".zattrs");
    if path.exists() { read_json(&path) } else { Ok(json!({})) }
}

/// Writes `array` to `dir`, chunked by `chunk_rows` along the first axis. The last
/// chunk is stored at full size, padded with zeros, as Zarr v2 stores edge chunks.
pub fn write_array(dir: &Path, array: &Array, chunk_rows: usize) -> Result<(), ZarrError> {
    assert_eq!(array.shape.iter().product::<usize>(), array.data.len(), "shape and data agree");
    assert!(!array.shape.is_empty() && chunk_rows > 0);
    fs::create_dir_all(dir).map_err(io(dir))?;
    let rows = array.shape[0];
    let row_len: usize = array.shape[1..].iter().product();
    let mut chunks = array.shape.clone();
    chunks[0] = chunk_rows.min(rows.max(1));
    let dtype = array.data.dtype();
    let fill = if dtype == Dtype::I64 { json!(0) } else { json!(0.0) };
    write_json(
        &dir.join(".zarray"),
        &json!({
            "zarr_format": 2, "shape": array.shape, "chunks": chunks, "dtype": dtype.code(),
            "compressor": null, "fill_value": fill, "filters": null, "order": "C",
        }),
    )?;
    let suffix = ".0".repeat(array.shape.len() - 1);
    let full = chunks[0] * row_len * dtype.size();
    for (k, start) in (0..rows).step_by(chunks[0]).enumerate() {
        let end = (start + chunks[0]).min(rows);
        let mut bytes = array.data.bytes(start * row_len..end * row_len);
        bytes.resize(full, 0);
        let path = dir.join(format!("{k}{suffix}"));
        fs::write(&path, bytes).map_err(io(&path))?;
    }
    Ok(())
}

/// Reads an array written by [`write_array`] (or any uncompressed, C-ordered Zarr
/// v2 array chunked along its first axis only).
pub fn read_array(dir: &Path) -> Result<Array, ZarrError> {
    let meta_path = dir.join(".zarray");
    let meta = read_json(&meta_path)?;
    let bad = |what: &str| format(&meta_path, what.to_string());
    let dims = |key: &str| -> Result<Vec<usize>, ZarrError> {
        meta[key]
            .as_array()
            .ok_or_else(|| bad(&format!("'{key}' is not a list")))?
            .iter()
            .map(|v| v.as_u64().map(|x| x as usize).ok_or_else(|| bad(&format!("'{key}' holds a non-integer"))))
            .collect()
    };
    let shape = dims("shape")?;
    let chunks = dims("chunks")?;
    if meta["zarr_format"] != json!(2) {
        return Err(bad("zarr_format is not 2"));
    }
    let dtype = meta["dtype"]
        .as_str()
        .and_then(Dtype::parse)
        .ok_or_else(|| bad(&format!("unsupported dtype {}", meta["dtype"])))?;
    if !meta["compressor"].is_null() || meta["order"] != json!("C") {
        return Err(bad("only uncompressed, C-ordered arrays are supported"));
    }
    if shape.is_empty() || chunks.len() != shape.len() || chunks[1..] != shape[1..] || chunks[0] == 0 {
        return Err(bad("only arrays chunked along the first axis are supported"));
    }
    let row_len: usize = shape[1..].iter().product();
    let full = chunks[0] * row_len * dtype.size();
    let suffix = ".0".repeat(shape.len() - 1);
    let mut bytes = Vec::with_capacity(shape[0] * row_len * dtype.size());
    for (k, start) in (0..shape[0]).step_by(chunks[0]).enumerate() {
        let path = dir.join(format!("{k}{suffix}"));
        let chunk = fs::read(&path).map_err(io(&path))?;
        if chunk.len() != full {
            return Err(format(&path, format!("chunk holds {} bytes, expected {full}", chunk.len())));
        }
        let rows = chunks[0].min(shape[0] - start);
        bytes.extend_from_slice(&chunk[..rows * row_len * dtype.size()]);
    }
    Ok(Array { shape, data: Data::from_bytes(dtype, &bytes) })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn arrays_round_trip_across_partial_chunks() {
        let dir = std::env::temp_dir().join(format!("equibench-zarr-{}", std::process::id()));
        let _ = fs::remove_dir_all(&dir);
        let a = Array { shape: vec![5, 2, 3], data: Data::F32((0..30).map(|x| x as f32 * 0.5).collect()) };
        write_array(&dir.join("a"), &a, 2).unwrap();
        assert_eq!(read_array(&dir.join("a")).unwrap(), a);
        assert_eq!(fs::read(dir.join("a/2.0.0")).unwrap().len(), 2 * 6 * 4, "edge chunk stored at full size");
        let e = Array { shape: vec![3], data: Data::I64(vec![4, 9, 12]) };
        write_array(&dir.join("e"), &e, 100).unwrap();
        assert_eq!(read_array(&dir.join("e")).unwrap(), e);
        // A truncated chunk is reported by file name.
        fs::write(dir.join("a/1.0.0"), [0u8; 5]).unwrap();
        let err = read_array(&dir.join("a")).unwrap_err().to_string();
        assert!(err.contains("a/1.0.0") && err.contains("5 bytes"), "{err}");
        let _ = fs::remove_dir_all(&dir);
    }
}
