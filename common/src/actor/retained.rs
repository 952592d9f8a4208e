//! The log of an actor's retained inputs: every message it handled on them, appended to
//! an anonymous file (gone with the process), so that state growing with the stream is
//! rebuilt after a restart by replay instead of being re-serialised in every snapshot.

use crate::bus::Received;
use std::fs::File;
use std::io::{BufReader, BufWriter, Read, Seek, SeekFrom, Write};

pub(crate) struct RetainedLog {
    file: Option<BufWriter<File>>,
    pub entries: u64,
    pub bytes: u64,
    /// A named log (durable state) is flushed after every entry, so a killed process
    /// leaves every handled message in it.
    flush_each: bool,
}

/// One logged message and the input it came through.
pub(crate) struct Entry {
    pub input: usize,
    pub msg: Received,
}

impl RetainedLog {
    pub fn new() -> Self {
        RetainedLog { file: None, entries: 0, bytes: 0, flush_each: false }
    }

    /// A log in a named file that outlives the process: the entries an earlier process
    /// wrote are kept (a torn last one, from a kill mid-write, is cut off), each shown to
    /// `each` on the way.
    pub fn open(path: &std::path::Path, mut each: impl FnMut(&Entry)) -> std::io::Result<Self> {
        let mut file = std::fs::OpenOptions::new().read(true).write(true).create(true).truncate(false).open(path)?;
        let len = file.metadata()?.len();
        let (mut entries, mut bytes, mut whole) = (0u64, 0u64, 0u64);
        {
            file.seek(SeekFrom::Start(0))?;
            let mut reader = BufReader::with_capacity(1 << 20, &mut file);
            while whole < len {
                match read_entry(&mut reader) {
                    Ok(entry) => {
                        each(&entry);
                        whole += 4 + 4 + entry.msg.key.len() as u64 + 8 + entry.msg.payload.len() as u64;
                        entries += 1;
                        bytes += entry.msg.payload.len() as u64;
                    }
                    Err(_) => break,
                }
            }
        }
        file.set_len(whole)?;
        file.seek(SeekFrom::End(0))?;
        Ok(RetainedLog { file: Some(BufWriter::with_capacity(1 << 20, file)), entries, bytes, flush_each: true })
    }

    pub fn append(&mut self, input: usize, msg: &Received) -> std::io::Result<()> {
        let file = match &mut self.file {
            Some(f) => f,
            None => self.file.insert(BufWriter::with_capacity(1 << 20, tempfile::tempfile()?)),
        };
        file.write_all(&(input as u32).to_le_bytes())?;
        file.write_all(&(msg.key.len() as u32).to_le_bytes())?;
        file.write_all(msg.key.as_bytes())?;
        file.write_all(&(msg.payload.len() as u64).to_le_bytes())?;
        file.write_all(&msg.payload)?;
        if self.flush_each {
            file.flush()?;
        }
        self.entries += 1;
        self.bytes += msg.payload.len() as u64;
        Ok(())
    }

    /// Every logged message, in order; the log stays as it is.
    pub fn replay(&mut self) -> std::io::Result<Vec<Entry>> {
        let Some(writer) = &mut self.file else { return Ok(Vec::new()) };
        writer.flush()?;
        let mut file = writer.get_ref().try_clone()?;
        file.seek(SeekFrom::Start(0))?;
        let mut reader = BufReader::with_capacity(1 << 20, file);
        let mut entries = Vec::with_capacity(self.entries as usize);
        for _ in 0..self.entries {
            entries.push(read_entry(&mut reader)?);
        }
        // Appends go on at the end.
        writer.get_mut().seek(SeekFrom::End(0))?;
        Ok(entries)
    }
}

fn read_entry(reader: &mut impl Read) -> std::io::Result<Entry> {
    let input = read_u32(reader)? as usize;
    let mut key = vec![0; read_u32(reader)? as usize];
    reader.read_exact(&mut key)?;
    let mut len = [0u8; 8];
    reader.read_exact(&mut len)?;
    let mut payload = vec![0; u64::from_le_bytes(len) as usize];
    reader.read_exact(&mut payload)?;
    let key = String::from_utf8(key).map_err(|e| std::io::Error::new(std::io::ErrorKind::InvalidData, e))?;
    Ok(Entry { input, msg: Received { key, payload } })
}

fn read_u32(r: &mut impl Read) -> std::io::Result<u32> {
    let mut b = [0u8; 4];
    r.read_exact(&mut b)?;
    Ok(u32::from_le_bytes(b))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_named_log_keeps_its_entries_across_opens_and_cuts_a_torn_tail() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("retained.log");
        let msg = |i: u8| Received { key: format!("k/{i}"), payload: vec![i; 50] };
        let mut log = RetainedLog::open(&path, |_| {}).unwrap();
        log.append(0, &msg(1)).unwrap();
        log.append(1, &msg(2)).unwrap();
        drop(log);
        // A kill in the middle of the third entry.
        let whole = std::fs::metadata(&path).unwrap().len();
        let mut f = std::fs::OpenOptions::new().append(true).open(&path).unwrap();
        f.write_all(&[0, 0, 0, 0, 3, 0, 0, 0, b'k']).unwrap();
        drop(f);
        let mut seen = Vec::new();
        let mut log = RetainedLog::open(&path, |e| seen.push(e.msg.key.clone())).unwrap();
        assert_eq!((log.entries, std::fs::metadata(&path).unwrap().len()), (2, whole));
        assert_eq!(seen, ["k/1", "k/2"], "the whole entries are shown on opening");
        log.append(0, &msg(3)).unwrap();
        let keys: Vec<String> = log.replay().unwrap().into_iter().map(|e| e.msg.key).collect();
        assert_eq!(keys, ["k/1", "k/2", "k/3"]);
    }

    #[test]
    fn replays_everything_appended_and_keeps_appending() {
        let mut log = RetainedLog::new();
        let msg = |i: u8| Received { key: format!("k/{i}"), payload: vec![i; 100 + i as usize] };
        for i in 0..3 {
            log.append(i as usize % 2, &msg(i)).unwrap();
        }
        let first = log.replay().unwrap();
        log.append(1, &msg(3)).unwrap();
        let all = log.replay().unwrap();
        assert_eq!(first.len(), 3);
        assert_eq!(all.len(), 4);
        for (i, e) in all.iter().enumerate() {
            assert_eq!(e.msg, msg(i as u8));
            assert_eq!(e.input, if i == 3 { 1 } else { i % 2 });
        }
        assert_eq!(log.bytes, 100 + 101 + 102 + 103);
    }
}
