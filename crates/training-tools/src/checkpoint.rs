//! Checkpoints: named arrays in one safetensors file with JSON metadata, written atomically (a
//! temporary file, synced, then renamed over the old one), so a crash while writing never
//! destroys the previous checkpoint.

use std::collections::{BTreeMap, HashMap};
use std::io::Write;
use std::path::Path;

use safetensors::tensor::{Dtype, TensorView};

#[derive(Clone, Debug, PartialEq)]
pub enum Array {
    F32(Vec<usize>, Vec<f32>),
    F64(Vec<usize>, Vec<f64>),
    Bytes(Vec<u8>),
}

#[derive(Clone, Debug, Default, PartialEq)]
pub struct Checkpoint {
    pub arrays: BTreeMap<String, Array>,
    pub metadata: BTreeMap<String, String>,
}

#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    #[error("cannot read {0}: {1}")]
    Io(String, String),
    #[error("{0} is not a quadnav checkpoint: {1}")]
    Format(String, String),
    #[error("{0}")]
    Mismatch(String),
}

impl Checkpoint {
    pub fn f32(&self, name: &str) -> Result<&[f32], CheckpointError> {
        match self.arrays.get(name) {
            Some(Array::F32(_, v)) => Ok(v),
            _ => Err(CheckpointError::Mismatch(format!("the checkpoint has no f32 array '{name}'"))),
        }
    }

    pub fn f64(&self, name: &str) -> Result<&[f64], CheckpointError> {
        match self.arrays.get(name) {
            Some(Array::F64(_, v)) => Ok(v),
            _ => Err(CheckpointError::Mismatch(format!("the checkpoint has no f64 array '{name}'"))),
        }
    }

    pub fn bytes(&self, name: &str) -> Option<&[u8]> {
        match self.arrays.get(name) {
            Some(Array::Bytes(v)) => Some(v),
            _ => None,
        }
    }

    pub fn meta(&self, key: &str) -> Result<&str, CheckpointError> {
        self.metadata
            .get(key)
            .map(String::as_str)
            .ok_or_else(|| CheckpointError::Mismatch(format!("the checkpoint has no '{key}' metadata")))
    }

    pub fn save_atomic(&self, path: &Path) -> std::io::Result<()> {
        let encoded: Vec<(String, Dtype, Vec<usize>, Vec<u8>)> = self
            .arrays
            .iter()
            .map(|(name, a)| match a {
                Array::F32(shape, v) => {
                    (name.clone(), Dtype::F32, shape.clone(), v.iter().flat_map(|x| x.to_le_bytes()).collect())
                }
                Array::F64(shape, v) => {
                    (name.clone(), Dtype::F64, shape.clone(), v.iter().flat_map(|x| x.to_le_bytes()).collect())
                }
                Array::Bytes(v) => (name.clone(), Dtype::U8, vec![v.len()], v.clone()),
            })
            .collect();
        let views = encoded
            .iter()
            .map(|(name, dtype, shape, data)| {
                TensorView::new(*dtype, shape.clone(), data)
                    .map(|view| (name.clone(), view))
                    .map_err(std::io::Error::other)
            })
            .collect::<std::io::Result<Vec<_>>>()?;
        let metadata: HashMap<String, String> = self.metadata.clone().into_iter().collect();
        let bytes = safetensors::serialize(views, Some(metadata)).map_err(std::io::Error::other)?;
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir)?;
        }
        let tmp = path.with_extension("safetensors.tmp");
        {
            let mut file = std::fs::File::create(&tmp)?;
            file.write_all(&bytes)?;
            file.sync_all()?;
        }
        std::fs::rename(&tmp, path)
    }

    pub fn load(path: &Path) -> Result<Self, CheckpointError> {
        let shown = path.display().to_string();
        let bytes = std::fs::read(path).map_err(|e| CheckpointError::Io(shown.clone(), e.to_string()))?;
        let format = |e: String| CheckpointError::Format(shown.clone(), e);
        let (_, header) = safetensors::SafeTensors::read_metadata(&bytes).map_err(|e| format(e.to_string()))?;
        let tensors = safetensors::SafeTensors::deserialize(&bytes).map_err(|e| format(e.to_string()))?;
        let mut arrays = BTreeMap::new();
        for (name, view) in tensors.iter() {
            let data = view.data();
            let array = match view.dtype() {
                Dtype::F32 => Array::F32(
                    view.shape().to_vec(),
                    data.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect(),
                ),
                Dtype::F64 => Array::F64(
                    view.shape().to_vec(),
                    data.chunks_exact(8).map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes"))).collect(),
                ),
                Dtype::U8 => Array::Bytes(data.to_vec()),
                other => return Err(format(format!("array '{name}' has unsupported type {other:?}"))),
            };
            arrays.insert(name.to_string(), array);
        }
        let metadata = header.metadata().clone().unwrap_or_default().into_iter().collect();
        Ok(Self { arrays, metadata })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_corrupt_files() {
        let dir = std::env::temp_dir().join(format!("quadnav-ckpt-{}", std::process::id()));
        let path = dir.join("a.safetensors");
        let mut c = Checkpoint::default();
        c.arrays.insert("w".into(), Array::F32(vec![2, 2], vec![1.0, -2.5, 3.25, f32::MIN_POSITIVE]));
        c.arrays.insert("n".into(), Array::F64(vec![1], vec![std::f64::consts::PI]));
        c.arrays.insert("env".into(), Array::Bytes(b"state".to_vec()));
        c.metadata.insert("layout".into(), "{}".into());
        c.save_atomic(&path).unwrap();
        assert_eq!(Checkpoint::load(&path).unwrap(), c);
        assert!(!path.with_extension("safetensors.tmp").exists());
        std::fs::write(&path, b"not a checkpoint at all").unwrap();
        let err = Checkpoint::load(&path).unwrap_err().to_string();
        assert!(err.contains("is not a quadnav checkpoint"), "{err}");
    }
}
