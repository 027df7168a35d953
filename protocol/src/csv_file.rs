//! The CSV outputs (metrics, states) of the server and the clients: rows appended to a buffer
//! (by sim-core's `records` writers, which do no IO) and written out in blocks, so neither a
//! long recording's memory nor a write per row grows with the run.

use std::fs::File;
use std::io::{self, BufWriter, Write as _};
use std::path::{Path, PathBuf};

/// The rows kept before they are written out.
const BLOCK: usize = 1 << 16;

/// A CSV file that could not be created or written.
#[derive(Debug, thiserror::Error)]
pub enum CsvFileError {
    /// The file could not be created (a missing folder, no permission).
    #[error("cannot create {}: {source}", path.display())]
    Create {
        /// The file.
        path: PathBuf,
        /// Why not.
        source: io::Error,
    },
    /// A write failed (a full disk).
    #[error("writing {}: {source}", path.display())]
    Write {
        /// The file.
        path: PathBuf,
        /// Why not.
        source: io::Error,
    },
}

/// A CSV file being written: its header at once, rows in blocks.
#[derive(Debug)]
pub struct CsvFile {
    out: BufWriter<File>,
    path: PathBuf,
    rows: String,
}

impl CsvFile {
    /// Creates (or truncates) `path` with the header line `header`.
    pub fn create(path: &Path, header: &str) -> Result<Self, CsvFileError> {
        let file = File::create(path).map_err(|source| CsvFileError::Create { path: path.to_path_buf(), source })?;
        let mut rows = String::with_capacity(BLOCK + BLOCK / 4);
        rows.push_str(header);
        rows.push('\n');
        Ok(CsvFile { out: BufWriter::new(file), path: path.to_path_buf(), rows })
    }

    /// The file's path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Appends rows with `write` (given the buffer), and writes the buffer out once it holds a
    /// block.
    pub fn append(&mut self, write: impl FnOnce(&mut String)) -> Result<(), CsvFileError> {
        write(&mut self.rows);
        if self.rows.len() >= BLOCK {
            self.write_rows()?;
        }
        Ok(())
    }

    /// Everything appended so far on disk; the file stays open for more.
    pub fn flush(&mut self) -> Result<(), CsvFileError> {
        self.write_rows()?;
        self.out.flush().map_err(|source| CsvFileError::Write { path: self.path.clone(), source })
    }

    fn write_rows(&mut self) -> Result<(), CsvFileError> {
        let result = self.out.write_all(self.rows.as_bytes());
        self.rows.clear();
        result.map_err(|source| CsvFileError::Write { path: self.path.clone(), source })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dir(test: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("sim-protocol-csv-{test}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn rows_reach_the_file_in_blocks_and_all_of_them_at_a_flush() {
        let d = dir("blocks");
        let path = d.join("m.csv");
        let mut f = CsvFile::create(&path, "step,d").unwrap();
        f.append(|s| s.push_str("0,1.0\n")).unwrap();
        assert_eq!(std::fs::metadata(&path).unwrap().len(), 0, "one short row is kept, not written");
        let row = "1,0.5\n";
        for _ in 0..BLOCK / row.len() + 1 {
            f.append(|s| s.push_str(row)).unwrap();
        }
        assert!(f.rows.len() < BLOCK, "a full block was handed on: {} bytes kept", f.rows.len());
        f.flush().unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(text.starts_with("step,d\n0,1.0\n1,0.5\n"), "in order");
        assert_eq!(text.lines().count(), 2 + BLOCK / row.len() + 1, "every row, once");
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn a_file_that_cannot_be_created_is_refused_naming_it() {
        let d = dir("missing");
        let path = d.join("no-such-folder").join("s.csv");
        let e = CsvFile::create(&path, "h").unwrap_err().to_string();
        assert!(e.starts_with("cannot create ") && e.contains("no-such-folder/s.csv"), "{e}");
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn a_full_disk_is_a_write_error_naming_the_file() {
        // /dev/full takes the open and refuses every write with ENOSPC.
        let Ok(mut f) = CsvFile::create(Path::new("/dev/full"), "h") else { return };
        let e = f.flush().unwrap_err().to_string();
        assert!(e.starts_with("writing /dev/full: "), "{e}");
    }
}
