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
}

/// One logged message and the input it came through.
pub(crate) struct Entry {
    pub input: usize,
    pub msg: Received,
}

impl RetainedLog {
    pub fn new() -> Self {
        RetainedLog { file: None, entries: 0, bytes: 0 }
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
            let input = read_u32(&mut reader)? as usize;
            let mut key = vec![0; read_u32(&mut reader)? as usize];
            reader.read_exact(&mut key)?;
            let mut len = [0u8; 8];
            reader.read_exact(&mut len)?;
            let mut payload = vec![0; u64::from_le_bytes(len) as usize];
            reader.read_exact(&mut payload)?;
            let key = String::from_utf8(key).map_err(|e| std::io::Error::new(std::io::ErrorKind::InvalidData, e))?;
            entries.push(Entry { input, msg: Received { key, payload } });
        }
        // Appends go on at the end.
        writer.get_mut().seek(SeekFrom::End(0))?;
        Ok(entries)
    }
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
