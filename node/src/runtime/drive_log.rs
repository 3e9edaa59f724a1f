//! The master's recording on disk: every drive is a file in the data directory
//! (`drive-NNN.mprd`), append-only, a sequence of chunks. Each chunk is a [`DriveData`] holding
//! the cycles, events and fault decisions closed since the one before, behind its length (4 bytes,
//! little endian) and the wire's schema version. The actor hands a chunk over about once a second;
//! a thread of its own writes and syncs it, so a crash loses at most the last second and a SIGTERM
//! nothing. [`read`] joins the chunks of a file again; a chunk cut off by a crash ends it.

use crate::wire;
use mprd_common::messages::DriveData;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::mpsc::{sync_channel, Receiver, SyncSender, TrySendError};
use tokio::sync::oneshot;

/// The largest chunk a reader accepts (bytes): a second of a large fleet's drive is far smaller.
pub const MAX_CHUNK_BYTES: usize = 64 << 20;
/// The largest recording file [`read`] takes (bytes).
pub const MAX_FILE_BYTES: u64 = 16 << 30;
/// The data directory of a master started now without `--data-dir`: `runs/<fleet>/<UTC start
/// time>/` under the working directory, e.g. `runs/trio/20261217T075600Z`.
pub fn default_dir(fleet: &str) -> PathBuf {
    let secs = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs());
    PathBuf::from("runs").join(fleet).join(utc_stamp(secs))
}

/// `secs` since the Unix epoch as `YYYYMMDDTHHMMSSZ` (the proleptic Gregorian calendar).
fn utc_stamp(secs: u64) -> String {
    let (days, rest) = ((secs / 86_400) as i64, secs % 86_400);
    // Days to civil date (H. Hinnant's algorithm).
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    format!("{year:04}{month:02}{day:02}T{:02}{:02}{:02}Z", rest / 3600, rest / 60 % 60, rest % 60)
}

/// Requests queued for the writer thread (the actor never waits for room).
const QUEUE: usize = 64;

/// What the writer thread is asked to do.
enum Request {
    /// A new drive: a new file.
    Begin,
    /// Append a chunk.
    Append(Box<DriveData>),
    /// Read the current drive's file back (everything appended before is written first).
    Read(oneshot::Sender<Result<DriveData, String>>),
}

/// The handle of the writer thread.
pub struct DriveLog {
    dir: PathBuf,
    requests: Option<SyncSender<Request>>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl DriveLog {
    /// Creates `dir` (and its parents) and starts the writer thread; an error names the
    /// directory.
    pub fn create(dir: &Path) -> Result<DriveLog, String> {
        std::fs::create_dir_all(dir).map_err(|e| format!("cannot create the data directory {}: {e}", dir.display()))?;
        let probe = dir.join(".mprd-write-test");
        std::fs::write(&probe, b"")
            .map_err(|e| format!("cannot write in the data directory {}: {e}", dir.display()))?;
        let _ = std::fs::remove_file(&probe);
        let (tx, rx) = sync_channel(QUEUE);
        let writer = Writer { dir: dir.to_path_buf(), file: None, drives: 0 };
        let thread = std::thread::Builder::new()
            .name("mprd-drive-log".into())
            .spawn(move || writer.serve(rx))
            .map_err(|e| format!("cannot start the recording's writer thread: {e}"))?;
        Ok(DriveLog { dir: dir.to_path_buf(), requests: Some(tx), thread: Some(thread) })
    }

    /// The data directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    fn send(&self, request: Request) -> bool {
        match self.requests.as_ref().map(|r| r.try_send(request)) {
            Some(Ok(())) => true,
            Some(Err(TrySendError::Full(_))) => {
                tracing::error!("the recording's writer is {QUEUE} chunks behind: a chunk is lost");
                false
            }
            _ => false,
        }
    }

    /// Starts the file of a new drive.
    pub fn begin(&self) {
        self.send(Request::Begin);
    }

    /// Appends `chunk` to the current drive's file.
    pub fn append(&self, chunk: DriveData) {
        self.send(Request::Append(Box::new(chunk)));
    }

    /// The current drive's recording as on disk, once everything appended before is written.
    pub fn read(&self) -> oneshot::Receiver<Result<DriveData, String>> {
        let (tx, rx) = oneshot::channel();
        self.send(Request::Read(tx));
        rx
    }
}

impl Drop for DriveLog {
    /// Everything handed over is written before the node ends.
    fn drop(&mut self) {
        self.requests = None;
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

struct Writer {
    dir: PathBuf,
    file: Option<(PathBuf, std::fs::File)>,
    drives: u32,
}

impl Writer {
    fn serve(mut self, requests: Receiver<Request>) {
        while let Ok(request) = requests.recv() {
            match request {
                Request::Begin => self.begin(),
                Request::Append(chunk) => {
                    if let Err(e) = self.append(&chunk) {
                        tracing::error!("the recording: {e}");
                    }
                }
                Request::Read(reply) => {
                    let data = match &self.file {
                        Some((path, _)) => read(path),
                        None => Ok(DriveData::default()),
                    };
                    let _ = reply.send(data);
                }
            }
        }
    }

    fn begin(&mut self) {
        self.file = None;
        loop {
            self.drives += 1;
            let path = self.dir.join(format!("drive-{:03}.mprd", self.drives));
            match std::fs::OpenOptions::new().append(true).create_new(true).open(&path) {
                Ok(f) => {
                    tracing::info!("recording the drive to {}", path.display());
                    self.file = Some((path, f));
                    return;
                }
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => continue,
                Err(e) => {
                    tracing::error!("cannot create {}: {e}: this drive is not recorded on disk", path.display());
                    return;
                }
            }
        }
    }

    fn append(&mut self, chunk: &DriveData) -> Result<(), String> {
        let Some((path, file)) = self.file.as_mut() else { return Err("no drive begun: a chunk is lost".into()) };
        let body = wire::encode(chunk).map_err(|e| e.to_string())?;
        let mut bytes = Vec::with_capacity(body.len() + 4);
        bytes.extend_from_slice(&(body.len() as u32).to_le_bytes());
        bytes.extend_from_slice(&body);
        file.write_all(&bytes).map_err(|e| format!("cannot write {}: {e}", path.display()))?;
        // Synced: what was handed over survives a crash of the machine too.
        file.sync_data().map_err(|e| format!("cannot sync {}: {e}", path.display()))
    }
}

/// Reads a recording file: its chunks joined into one [`DriveData`]. A chunk cut off at the end
/// (a crash while it was written) is left out; anything else unreadable is an error naming the
/// file and the byte offset.
pub fn read(path: &Path) -> Result<DriveData, String> {
    let bytes = crate::files::read_capped(path, MAX_FILE_BYTES)?;
    let name = path.display();
    let mut data = DriveData::default();
    let mut at = 0usize;
    while at + 4 <= bytes.len() {
        let len = u32::from_le_bytes([bytes[at], bytes[at + 1], bytes[at + 2], bytes[at + 3]]) as usize;
        if len > MAX_CHUNK_BYTES {
            return Err(format!("{name}: byte {at}: a chunk of {len} bytes: not a recording, or corrupt"));
        }
        let Some(body) = bytes.get(at + 4..at + 4 + len) else { break };
        let chunk: DriveData = wire::decode(body, &format!("{name}: byte {at}"))
            .map_err(|e| format!("{e} (not a recording, or corrupt)"))?;
        data.cycle_us = chunk.cycle_us;
        data.robots = chunk.robots;
        data.cycles.extend(chunk.cycles);
        data.events.extend(chunk.events);
        data.fault_events.extend(chunk.fault_events);
        at += 4 + len;
    }
    Ok(data)
}

#[cfg(test)]
mod tests {
    use super::*;
    use mprd_common::messages::CycleRecord;

    fn chunk(ks: std::ops::Range<u64>, event: &str) -> DriveData {
        DriveData {
            cycle_us: 20_000,
            robots: vec!["a".into()],
            cycles: ks
                .map(|k| CycleRecord {
                    k,
                    t_us: k * 20_000,
                    xi_m: [0.1, 0.0, 0.0],
                    align: false,
                    robots: Vec::new(),
                    pose: [0.0; 3],
                    twist: [0.0; 3],
                    robot_poses: Vec::new(),
                })
                .collect(),
            events: vec![event.into()],
            fault_events: Vec::new(),
        }
    }

    #[test]
    fn start_times_are_utc_stamps() {
        assert_eq!(utc_stamp(0), "19700101T000000Z");
        assert_eq!(utc_stamp(1_797_493_627), "20261217T074707Z");
        assert_eq!(utc_stamp(951_782_400), "20000229T000000Z");
    }

    #[test]
    fn chunks_join_and_a_cut_off_tail_is_left_out() {
        let dir = std::env::temp_dir().join(format!("mprd-drive-log-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let log = DriveLog::create(&dir).unwrap_or_else(|e| panic!("{e}"));
        log.begin();
        log.append(chunk(0..50, "one"));
        log.append(chunk(50..100, "two"));
        let data = log.read().blocking_recv().unwrap_or_else(|e| panic!("{e}")).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(data.cycles.len(), 100);
        assert_eq!(data.cycles.iter().map(|c| c.k).collect::<Vec<_>>(), (0..100).collect::<Vec<_>>());
        assert_eq!(data.events, vec!["one".to_string(), "two".to_string()]);
        drop(log);
        // A crash in mid-write: the partial chunk is left out, the rest reads.
        let path = dir.join("drive-001.mprd");
        let mut bytes = std::fs::read(&path).unwrap_or_default();
        let whole = bytes.len();
        bytes.extend_from_slice(&1000u32.to_le_bytes());
        bytes.extend_from_slice(&[7; 10]);
        std::fs::write(&path, &bytes).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(read(&path).map(|d| d.cycles.len()), Ok(100));
        // Garbage is an error naming the file and the offset.
        bytes.truncate(whole);
        bytes.extend_from_slice(&4u32.to_le_bytes());
        bytes.extend_from_slice(&[1, 2, 3, 4]);
        std::fs::write(&path, &bytes).unwrap_or_else(|e| panic!("{e}"));
        let e = read(&path).err().unwrap_or_default();
        assert!(e.contains("drive-001.mprd") && e.contains(&format!("byte {whole}")), "{e}");
        // A new drive gets a new file.
        let log = DriveLog::create(&dir).unwrap_or_else(|e| panic!("{e}"));
        log.begin();
        log.append(chunk(0..1, "three"));
        drop(log);
        assert!(dir.join("drive-002.mprd").is_file());
        let _ = std::fs::remove_dir_all(&dir);
    }
}
