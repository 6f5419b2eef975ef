//! An episode dumped to a folder, so that another implementation (the Python reference, a cold-start
//! child) can replay exactly the observations aeronav saw and compare its decisions:
//!
//! ```text
//! DIR/meta.json           DumpMeta: pipeline, bundle, instruction, start pose, plugin configuration
//! DIR/steps.json          [DumpStep]: pose, observation files, aeronav's decision (with timings)
//! DIR/views/NNNN.npy      the camera view, uint8 [H, W, 3]
//! DIR/maps/NNNN.npy       CityNav's landmark map, uint8 [H, W, 3]
//! ```
//!
//! One entry per `Episode::step` call (asking is disabled, so there is exactly one per world step).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use aeronav_core::navigator::{Decision, PipelineKind, Pose};
use serde::{Deserialize, Serialize};

use crate::error::{BenchError, Result};

pub const DUMP_FORMAT: u32 = 1;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DumpMeta {
    pub format: u32,
    pub pipeline: PipelineKind,
    /// The bundle directory the navigator was opened from (absolute).
    pub bundle: PathBuf,
    pub instruction: String,
    pub start: Pose,
    pub world_seed: u64,
    pub episode_id: String,
    /// Plugin kind → the fields that replaced the manifest's configuration.
    pub plugin_overrides: BTreeMap<String, serde_json::Value>,
    /// Plugin kind → the configuration each plugin instance was created with (manifest merged with
    /// the overrides); defaults of fields not listed are the plugins' documented defaults.
    pub plugin_configs: BTreeMap<String, serde_json::Value>,
    /// The manifest's `pipelines.<pipeline>` parameters.
    pub pipeline_params: serde_json::Value,
    pub ask: bool,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DumpStep {
    pub index: usize,
    pub pose: Pose,
    /// Relative to the dump directory.
    pub view: String,
    pub landmark_map: Option<String>,
    pub decision: Decision,
}

/// Writes `.npy` version 1.0 of a C-order uint8 array.
pub fn write_npy_u8(path: &Path, shape: &[usize], data: &[u8]) -> Result<()> {
    let expected: usize = shape.iter().product();
    if expected != data.len() {
        return Err(BenchError::invalid(
            format!("npy {}", path.display()),
            format!("{expected} bytes for shape {shape:?}"),
            format!("{} bytes", data.len()),
        ));
    }
    let dims: Vec<String> = shape.iter().map(|d| d.to_string()).collect();
    let shape_text = if dims.len() == 1 {
        format!("({},)", dims[0])
    } else {
        format!("({})", dims.join(", "))
    };
    let mut header = format!("{{'descr': '|u1', 'fortran_order': False, 'shape': {shape_text}, }}");
    // Magic (6) + version (2) + length (2) + header + '\n' is padded to a multiple of 64.
    while (10 + header.len() + 1) % 64 != 0 {
        header.push(' ');
    }
    header.push('\n');
    let mut bytes = Vec::with_capacity(10 + header.len() + data.len());
    bytes.extend_from_slice(b"\x93NUMPY\x01\x00");
    bytes.extend_from_slice(&(header.len() as u16).to_le_bytes());
    bytes.extend_from_slice(header.as_bytes());
    bytes.extend_from_slice(data);
    std::fs::write(path, bytes).map_err(|e| BenchError::io(path, "cannot write", e))
}

/// Reads a uint8 [H, W, 3] `.npy` image (version 1 or 2, C order, as NumPy and
/// [`write_npy_u8`] write it); returns (width, height, pixels).
pub fn read_rgb_npy(path: &Path) -> Result<(usize, usize, Vec<u8>)> {
    let bytes = std::fs::read(path).map_err(|e| BenchError::io(path, "cannot read", e))?;
    let bad = |m: String| BenchError::format(path, m);
    if bytes.len() < 12 || &bytes[..6] != b"\x93NUMPY" {
        return Err(bad("expected the NumPy magic \\x93NUMPY".into()));
    }
    let (len, start) = match bytes[6] {
        1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10),
        2 => (
            u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize,
            12,
        ),
        v => {
            return Err(bad(format!(
                "expected npy format version 1 or 2, found {v}"
            )))
        }
    };
    let header = bytes
        .get(start..start + len)
        .map(String::from_utf8_lossy)
        .ok_or_else(|| bad("truncated header".into()))?;
    if !header.contains("'descr': '|u1'") || !header.contains("'fortran_order': False") {
        return Err(bad(format!(
            "expected a C-order uint8 array ('|u1'), found header {}",
            header.trim()
        )));
    }
    let dims: Vec<usize> = header
        .split_once("'shape': (")
        .and_then(|(_, rest)| rest.split_once(')'))
        .map(|(inner, _)| {
            inner
                .split(',')
                .filter(|d| !d.trim().is_empty())
                .filter_map(|d| d.trim().parse().ok())
                .collect()
        })
        .unwrap_or_default();
    let &[h, w, 3] = dims.as_slice() else {
        return Err(bad(format!(
            "expected a [H, W, 3] image, found shape {dims:?}"
        )));
    };
    let data = &bytes[start + len..];
    if data.len() != h * w * 3 {
        return Err(bad(format!(
            "expected {} data bytes for shape [{h}, {w}, 3], found {}",
            h * w * 3,
            data.len()
        )));
    }
    Ok((w, h, data.to_vec()))
}

fn write_json(path: &Path, value: &impl Serialize) -> Result<()> {
    let text = serde_json::to_string_pretty(value)
        .map_err(|e| BenchError::format(path, format!("cannot serialise: {e}")))?;
    std::fs::write(path, text).map_err(|e| BenchError::io(path, "cannot write", e))
}

fn read_json<T: for<'de> Deserialize<'de>>(path: &Path) -> Result<T> {
    let text = std::fs::read_to_string(path).map_err(|e| BenchError::io(path, "cannot read", e))?;
    serde_json::from_str(&text).map_err(|e| BenchError::format(path, e.to_string()))
}

/// Collects an episode into a dump folder as it runs.
pub struct DumpWriter {
    dir: PathBuf,
    meta: DumpMeta,
    steps: Vec<DumpStep>,
}

impl DumpWriter {
    /// Creates (or empties of earlier dumps) `dir` with its `views/` and `maps/` folders.
    pub fn create(dir: &Path, meta: DumpMeta) -> Result<DumpWriter> {
        for sub in ["views", "maps"] {
            let d = dir.join(sub);
            if d.is_dir() {
                std::fs::remove_dir_all(&d).map_err(|e| BenchError::io(&d, "cannot empty", e))?;
            }
            std::fs::create_dir_all(&d).map_err(|e| BenchError::io(&d, "cannot create", e))?;
        }
        Ok(DumpWriter {
            dir: dir.to_path_buf(),
            meta,
            steps: Vec::new(),
        })
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Records one step: writes its images and keeps the decision for `steps.json`.
    pub fn push(
        &mut self,
        pose: Pose,
        view: (usize, usize, &[u8]),
        landmark_map: Option<(usize, usize, &[u8])>,
        decision: &Decision,
    ) -> Result<()> {
        let index = self.steps.len();
        let view_name = format!("views/{index:04}.npy");
        write_npy_u8(&self.dir.join(&view_name), &[view.1, view.0, 3], view.2)?;
        let map_name = match landmark_map {
            None => None,
            Some((w, h, data)) => {
                let name = format!("maps/{index:04}.npy");
                write_npy_u8(&self.dir.join(&name), &[h, w, 3], data)?;
                Some(name)
            }
        };
        self.steps.push(DumpStep {
            index,
            pose,
            view: view_name,
            landmark_map: map_name,
            decision: decision.clone(),
        });
        Ok(())
    }

    /// Writes `meta.json` and `steps.json`.
    pub fn finish(self) -> Result<Dump> {
        write_json(&self.dir.join("meta.json"), &self.meta)?;
        write_json(&self.dir.join("steps.json"), &self.steps)?;
        Ok(Dump {
            dir: self.dir,
            meta: self.meta,
            steps: self.steps,
        })
    }
}

/// A dump read back.
#[derive(Debug, Clone)]
pub struct Dump {
    pub dir: PathBuf,
    pub meta: DumpMeta,
    pub steps: Vec<DumpStep>,
}

impl Dump {
    pub fn read(dir: &Path) -> Result<Dump> {
        let meta: DumpMeta = read_json(&dir.join("meta.json"))?;
        if meta.format != DUMP_FORMAT {
            return Err(BenchError::format(
                &dir.join("meta.json"),
                format!(
                    "field `format`: expected {DUMP_FORMAT}, found {}",
                    meta.format
                ),
            ));
        }
        let steps = read_json(&dir.join("steps.json"))?;
        Ok(Dump {
            dir: dir.to_path_buf(),
            meta,
            steps,
        })
    }

    /// Writes `steps.json` again (after a test altered a decision).
    pub fn rewrite_steps(&self) -> Result<()> {
        write_json(&self.dir.join("steps.json"), &self.steps)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn npy_images_round_trip_through_the_core_reader() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.npy");
        let pixels: Vec<u8> = (0..2 * 3 * 3).map(|i| i as u8 * 11).collect();
        write_npy_u8(&path, &[2, 3, 3], &pixels).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        // The data starts on a 64-byte boundary as NumPy writes it.
        assert_eq!((bytes.len() - pixels.len()) % 64, 0);
        assert_eq!(read_rgb_npy(&path).unwrap(), (3, 2, pixels));
        let e = write_npy_u8(&path, &[2, 2, 3], &[0; 5]).unwrap_err();
        assert!(e.to_string().contains("12 bytes"), "{e}");
        std::fs::write(&path, &bytes[..bytes.len() - 1]).unwrap();
        let e = read_rgb_npy(&path).unwrap_err().to_string();
        assert!(e.contains("18 data bytes") && e.contains("found 17"), "{e}");
    }
}
