//! TensorBoard event files, written live into `RUN_DIR/tb/` (`run.tensorboard`): every figure of
//! train.csv, evals.csv and compat.csv as a scalar (`train/<column>`, `eval/<column>`,
//! `compat/<column>`) at its row's env steps, so that `tensorboard --logdir runs` shows every run
//! of a folder side by side while they train.
//!
//! The format is TensorFlow's: a file of TFRecords (an 8-byte little-endian length, its masked
//! CRC-32C, the data, the data's masked CRC-32C), each an `Event` protobuf (`wall_time`, `step`
//! and a `Summary` of tag/`simple_value` pairs, or the leading `file_version`). Every event is
//! flushed as it is written, so a killed run leaves at most its last record cut short, which
//! TensorBoard's reader passes over. A resumed run rewrites its files without the events after
//! its checkpoint and goes on in a new file: the curves continue without a duplicate step.

use anyhow::{Context, Result};
use prost::Message;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

/// `tensorflow.Event`, the fields written here.
#[derive(Clone, PartialEq, prost::Message)]
struct Event {
    #[prost(double, tag = "1")]
    wall_time: f64,
    #[prost(int64, tag = "2")]
    step: i64,
    #[prost(string, optional, tag = "3")]
    file_version: Option<String>,
    #[prost(message, optional, tag = "5")]
    summary: Option<Summary>,
}

/// `tensorflow.Summary`.
#[derive(Clone, PartialEq, prost::Message)]
struct Summary {
    #[prost(message, repeated, tag = "1")]
    value: Vec<SummaryValue>,
}

/// `tensorflow.Summary.Value`, a scalar.
#[derive(Clone, PartialEq, prost::Message)]
struct SummaryValue {
    #[prost(string, tag = "1")]
    tag: String,
    #[prost(float, optional, tag = "2")]
    simple_value: Option<f32>,
}

/// The folder of a run's event files.
pub fn folder(run_dir: &Path) -> PathBuf {
    run_dir.join("tb")
}

fn masked_crc(bytes: &[u8]) -> u32 {
    let crc = crc32c::crc32c(bytes);
    crc.rotate_right(15).wrapping_add(0xa282_ead8)
}

fn frame(data: &[u8]) -> Vec<u8> {
    let length = (data.len() as u64).to_le_bytes();
    let mut record = Vec::with_capacity(data.len() + 16);
    record.extend_from_slice(&length);
    record.extend_from_slice(&masked_crc(&length).to_le_bytes());
    record.extend_from_slice(data);
    record.extend_from_slice(&masked_crc(data).to_le_bytes());
    record
}

/// The events of a file's bytes, up to the first record that is cut short or fails its checksum.
fn events(bytes: &[u8]) -> Vec<Event> {
    let mut out = Vec::new();
    let mut at = 0;
    while let Some(header) = bytes.get(at..at + 12) {
        let length = u64::from_le_bytes(header[..8].try_into().expect("8 bytes"));
        if masked_crc(&header[..8]) != u32::from_le_bytes(header[8..12].try_into().expect("4 bytes")) {
            break;
        }
        let Some(end) = usize::try_from(length).ok().and_then(|l| (at + 12).checked_add(l)) else { break };
        let (Some(data), Some(crc)) = (bytes.get(at + 12..end), bytes.get(end..end + 4)) else { break };
        if masked_crc(data) != u32::from_le_bytes(crc.try_into().expect("4 bytes")) {
            break;
        }
        let Ok(event) = Event::decode(data) else { break };
        out.push(event);
        at = end + 4;
    }
    out
}

fn now() -> f64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0.0, |d| d.as_secs_f64())
}

/// One run's event file, open for appending.
pub struct EventWriter {
    file: BufWriter<File>,
    path: PathBuf,
}

impl EventWriter {
    /// A new event file in `RUN_DIR/tb/` (named as TensorFlow names them, so that TensorBoard
    /// reads the files of a run in the order they were made).
    pub fn create(run_dir: &Path) -> Result<Self> {
        let dir = folder(run_dir);
        std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
        let host = std::fs::read_to_string("/proc/sys/kernel/hostname").map(|h| h.trim().to_string()).unwrap_or_else(|_| "host".into());
        let stamp = now() as u64;
        let mut n = 0;
        let path = loop {
            let path = dir.join(format!("events.out.tfevents.{stamp:010}.{host}.{}.{n}", std::process::id()));
            if !path.exists() {
                break path;
            }
            n += 1;
        };
        let file = File::create(&path).with_context(|| format!("creating {}", path.display()))?;
        let mut writer = Self { file: BufWriter::new(file), path };
        writer.write(&Event { wall_time: now(), step: 0, file_version: Some("brain.Event:2".into()), summary: None })?;
        Ok(writer)
    }

    /// Reopens a run's event files after a resume from a checkpoint at `env_steps`: each file
    /// keeps its events up to that step (a record cut short by a kill goes too), and the run
    /// goes on in a new file.
    pub fn resume(run_dir: &Path, env_steps: u64) -> Result<Self> {
        let dir = folder(run_dir);
        if let Ok(entries) = std::fs::read_dir(&dir) {
            for path in entries.filter_map(|e| e.ok().map(|e| e.path())).filter(|p| p.file_name().and_then(|n| n.to_str()).is_some_and(|n| n.contains("tfevents"))) {
                let bytes = std::fs::read(&path).with_context(|| format!("reading {}", path.display()))?;
                let kept: Vec<u8> = events(&bytes).into_iter().filter(|e| e.summary.is_none() || e.step as u64 <= env_steps).flat_map(|e| frame(&e.encode_to_vec())).collect();
                if kept != bytes {
                    let tmp = path.with_extension("tmp");
                    std::fs::write(&tmp, &kept).with_context(|| format!("writing {}", tmp.display()))?;
                    std::fs::rename(&tmp, &path).with_context(|| format!("replacing {}", path.display()))?;
                }
            }
        }
        Self::create(run_dir)
    }

    fn write(&mut self, event: &Event) -> Result<()> {
        self.file.write_all(&frame(&event.encode_to_vec())).and_then(|()| self.file.flush()).with_context(|| format!("writing {}", self.path.display()))
    }

    /// One event at `step` of the finite `values`, each under `<prefix>/<name>`.
    pub fn scalars(&mut self, prefix: &str, step: u64, values: &[(String, f64)]) -> Result<()> {
        let value = values.iter().filter(|(_, v)| v.is_finite()).map(|(name, v)| SummaryValue { tag: format!("{prefix}/{name}"), simple_value: Some(*v as f32) }).collect::<Vec<_>>();
        if value.is_empty() {
            return Ok(());
        }
        self.write(&Event { wall_time: now(), step: step as i64, file_version: None, summary: Some(Summary { value }) })
    }
}

/// The numeric fields of a serialized row but `env_steps` (the step), by name.
pub fn figures<R: serde::Serialize>(row: &R) -> Vec<(String, f64)> {
    match serde_json::to_value(row) {
        Ok(serde_json::Value::Object(fields)) => fields.into_iter().filter(|(k, _)| k != "env_steps").filter_map(|(k, v)| Some((k, v.as_f64()?))).collect(),
        _ => Vec::new(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_masked_crc_is_tensorflows() {
        // TensorFlow's own figures: crc32c("123456789") = 0xe3069283 (RFC 3720), masked as
        // ((crc >> 15) | (crc << 17)) + 0xa282ead8 = 0xc78ab0e5 (worked by hand).
        assert_eq!(crc32c::crc32c(b"123456789"), 0xe306_9283);
        assert_eq!(masked_crc(b"123456789"), 0xc78a_b0e5);
    }

    #[test]
    fn events_read_back_and_a_resume_drops_those_after_the_checkpoint_and_a_cut_record() {
        let run_dir = std::env::temp_dir().join(format!("cocrit-tb-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&run_dir);
        let mut writer = EventWriter::create(&run_dir).unwrap();
        for step in [1000u64, 2000, 3000] {
            writer.scalars("train", step, &[("critic_loss".into(), step as f64 / 1000.0), ("baseline".into(), f64::NAN)]).unwrap();
        }
        let path = writer.path.clone();
        drop(writer);
        let mut bytes = std::fs::read(&path).unwrap();
        let read = events(&bytes);
        assert_eq!(read.len(), 4, "the version and three rows");
        assert_eq!(read[0].file_version.as_deref(), Some("brain.Event:2"));
        let third = read[3].summary.as_ref().unwrap();
        assert_eq!((read[3].step, third.value.len(), third.value[0].tag.as_str(), third.value[0].simple_value), (3000, 1, "train/critic_loss", Some(3.0)), "a NaN is left out");
        bytes.truncate(bytes.len() - 3);
        std::fs::write(&path, &bytes).unwrap();
        assert_eq!(events(&bytes).len(), 3, "a record cut short is passed over");

        let mut resumed = EventWriter::resume(&run_dir, 1000).unwrap();
        resumed.scalars("train", 2000, &[("critic_loss".into(), 20.0)]).unwrap();
        let steps: Vec<i64> = events(&std::fs::read(&path).unwrap()).iter().map(|e| e.step).collect();
        assert_eq!(steps, [0, 1000], "the old file keeps what the checkpoint covers");
        let new: Vec<(i64, f32)> = events(&std::fs::read(&resumed.path).unwrap()).iter().filter_map(|e| Some((e.step, e.summary.as_ref()?.value[0].simple_value?))).collect();
        assert_eq!(new, [(2000, 20.0)]);
        assert!(resumed.path > path, "the new file sorts after the old one");
        std::fs::remove_dir_all(&run_dir).unwrap();
    }
}
