//! The local engine: each cell a `cocrit-experiment run-cell` child process on this machine,
//! `parallel` at a time, in the order they were handed; a cell's output goes to its
//! `.cells/<cell>.log`.

use super::{Backend, Task};
use crate::cell;
use anyhow::{Context, Result};
use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};

pub struct Local {
    runner: PathBuf,
    root: PathBuf,
    names: Vec<String>,
    parallel: usize,
    queued: VecDeque<usize>,
    running: Vec<(usize, Child)>,
    ended: Vec<usize>,
}

impl Local {
    /// `names`: every cell's name, by index; `runner`: this program.
    pub fn new(runner: &Path, root: &Path, names: Vec<String>, parallel: usize) -> Self {
        Self { runner: runner.to_path_buf(), root: root.to_path_buf(), names, parallel, queued: VecDeque::new(), running: Vec::new(), ended: Vec::new() }
    }

    fn start(&self, index: usize) -> Result<Child> {
        let name = &self.names[index];
        let log_path = cell::log_path(&self.root, name);
        let log = std::fs::OpenOptions::new().create(true).append(true).open(&log_path).with_context(|| format!("opening {}", log_path.display()))?;
        Command::new(&self.runner)
            .arg("run-cell")
            .arg(&self.root)
            .arg(name)
            .stdin(Stdio::null())
            .stdout(log.try_clone()?)
            .stderr(log)
            .spawn()
            .with_context(|| format!("starting {} run-cell", self.runner.display()))
    }
}

impl Backend for Local {
    fn submit(&mut self, cells: &[usize]) -> Result<()> {
        self.queued.extend(cells);
        Ok(())
    }

    fn poll(&mut self) -> Result<Vec<(usize, Task)>> {
        let mut k = 0;
        while k < self.running.len() {
            if self.running[k].1.try_wait()?.is_some() {
                let (index, _) = self.running.swap_remove(k);
                self.ended.push(index);
            } else {
                k += 1;
            }
        }
        while self.running.len() < self.parallel {
            let Some(index) = self.queued.pop_front() else { break };
            let child = self.start(index)?;
            self.running.push((index, child));
        }
        let queued = self.queued.iter().map(|&i| (i, Task::Queued));
        let running = self.running.iter().map(|(i, _)| (*i, Task::Running));
        Ok(queued.chain(running).chain(self.ended.iter().map(|&i| (i, Task::Ended))).collect())
    }

    fn cancel(&mut self) -> Result<()> {
        self.queued.clear();
        for (_, child) in &self.running {
            let _ = kill(Pid::from_raw(child.id() as i32), Signal::SIGTERM);
        }
        for (index, mut child) in self.running.drain(..) {
            child.wait()?;
            self.ended.push(index);
        }
        Ok(())
    }
}
