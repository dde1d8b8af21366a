//! Finished episodes of an evaluation, kept as they finish, so that an evaluation stopped
//! partway (killed, out of time, a crash in the graphics driver) resumes where it stopped
//! instead of starting over. Episodes are drawn from their number and the seed alone, so a
//! resumed evaluation gives the same records as one run straight through.

use std::collections::HashMap;
use std::io::{BufRead, Write};
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use crate::NavError;
use crate::evaluate::EpisodeRecord;

/// A file of JSON lines: the first names the evaluation (`key`), each further line is one
/// finished episode's record.
pub struct Journal {
    path: PathBuf,
    file: Mutex<std::fs::File>,
    finished: HashMap<usize, EpisodeRecord>,
}

fn io_error(path: &Path, e: impl std::fmt::Display) -> NavError {
    NavError::Io(format!("episode journal {}: {e}", path.display()))
}

impl Journal {
    /// Opens the journal at `path` for the evaluation named `key` (its settings; any text). The
    /// episodes of a journal with the same key are taken as finished; a journal of another
    /// evaluation is started afresh. A line that does not read as a record (the last one of a
    /// process killed while writing it) is ignored: that episode runs again.
    pub fn open(path: &Path, key: &str) -> Result<Self, NavError> {
        let header = serde_json::to_string(key).map_err(|e| io_error(path, e))?;
        let mut finished = HashMap::new();
        if let Ok(file) = std::fs::File::open(path) {
            let mut lines = std::io::BufReader::new(file).lines().map_while(Result::ok);
            if lines.next().is_some_and(|first| first == header) {
                for record in lines.filter_map(|line| serde_json::from_str::<EpisodeRecord>(&line).ok()) {
                    finished.insert(record.episode, record);
                }
            }
        }
        // Rewritten with the readable records only, so that a torn last line is not followed by
        // the next record on the same line; through a renamed copy, so that nothing finished is
        // lost if this process is stopped here.
        let mut numbers: Vec<_> = finished.keys().copied().collect();
        numbers.sort_unstable();
        let mut lines = vec![header];
        for e in numbers {
            lines.push(serde_json::to_string(&finished[&e]).map_err(|e| io_error(path, e))?);
        }
        let copy = path.with_extension("rewritten");
        std::fs::write(&copy, lines.join("\n") + "\n").map_err(|e| io_error(&copy, e))?;
        std::fs::rename(&copy, path).map_err(|e| io_error(path, e))?;
        let file = std::fs::OpenOptions::new().append(true).open(path).map_err(|e| io_error(path, e))?;
        Ok(Self { path: path.to_path_buf(), file: Mutex::new(file), finished })
    }

    /// How many episodes the journal held when it was opened.
    pub fn resumed(&self) -> usize {
        self.finished.len()
    }

    /// Episode `episode`'s record, if it finished in an earlier run.
    pub fn finished(&self, episode: usize) -> Option<EpisodeRecord> {
        self.finished.get(&episode).cloned()
    }

    /// Appends a finished episode, written through at once.
    pub fn record(&self, record: &EpisodeRecord) -> Result<(), NavError> {
        let line = serde_json::to_string(record).map_err(|e| io_error(&self.path, e))?;
        let mut file = self.file.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
        writeln!(file, "{line}").and_then(|()| file.flush()).map_err(|e| io_error(&self.path, e))
    }

    /// Deletes the journal once the evaluation's results are written.
    pub fn remove(self) -> Result<(), NavError> {
        drop(self.file);
        std::fs::remove_file(&self.path).map_err(|e| io_error(&self.path, e))
    }
}
