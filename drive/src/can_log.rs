//! A bus's traffic on disk in can-utils' `candump -l` format, one frame per line:
//!
//! ```text
//! (1766389234.012345) sim 080#
//! (1766389234.012471) sim 18A#00E1F505A0860100
//! ```
//!
//! Times are seconds since the Unix epoch on the time base of the bus (on a node, master time;
//! SPEC §9), identifiers three hex digits, data in upper-case hex: python-can's log reader,
//! SavvyCAN and cantools read it. The node hands each frame over to a bounded queue without
//! waiting or allocating ([`CanLogTap::record`]); a thread of its own drains the queue every
//! [`DRAIN_EVERY`], puts the frames in time order (a received frame may be handled a cycle after
//! a later one was sent) and writes them out. A frame the queue has no room for is counted and
//! reported, never waited for; a SIGKILL loses at most the last [`HOLD_BACK_US`] and a drain.

use crate::frame::CanFrame;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{sync_channel, Receiver, SyncSender, TryRecvError};
use std::sync::Arc;
use std::time::Duration;

/// Frames the queue holds: more than a second of a fully loaded 1 Mbit/s bus (≈ 9 000 frames/s
/// of 8 bytes) at [`DRAIN_EVERY`].
pub const QUEUE_FRAMES: usize = 16_384;
/// How often the writer thread drains the queue.
pub const DRAIN_EVERY: Duration = Duration::from_millis(25);
/// How long (µs) a frame is held back before it is written, so that a frame handled late still
/// goes in in time order.
pub const HOLD_BACK_US: u64 = 100_000;

/// One logged frame: its time stamp (µs on the bus's time base) and the frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Record {
    micros: u64,
    frame: CanFrame,
}

/// What the node side and the writer thread share.
#[derive(Debug, Default)]
struct Counters {
    /// Frames the queue had no room for.
    dropped: AtomicU64,
    /// Frames written to the file.
    written: AtomicU64,
    /// Set when the log closes: the writer writes out everything and ends.
    closing: AtomicBool,
}

/// Where a bus hands its frames to the log; cheap to clone, one per bus.
#[derive(Debug, Clone)]
pub struct CanLogTap {
    queue: SyncSender<Record>,
    counters: Arc<Counters>,
}

impl CanLogTap {
    /// Logs `frame`, on the bus at `micros` (µs on the bus's time base). Never waits: a frame
    /// the queue has no room for is counted as dropped.
    pub fn record(&self, micros: u64, frame: CanFrame) {
        // After the log has closed (Disconnected) a frame is not logged and not a loss either.
        if let Err(std::sync::mpsc::TrySendError::Full(_)) = self.queue.try_send(Record { micros, frame }) {
            self.counters.dropped.fetch_add(1, Ordering::Relaxed);
        }
    }
}

/// Errors of opening a CAN log.
#[derive(Debug, thiserror::Error)]
pub enum CanLogError {
    /// The channel name cannot stand in a candump line.
    #[error("CAN log channel name '{0}': expected 1–32 characters, none of them white space, '(' or ')'")]
    Channel(String),
    /// The file cannot be created.
    #[error("cannot create the CAN log {path}: {source}")]
    Create {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// The writer thread cannot be started.
    #[error("cannot start the CAN log's writer thread: {0}")]
    Thread(std::io::Error),
}

/// Checks that `channel` can stand as the interface name of a candump line.
pub fn check_channel(channel: &str) -> Result<(), CanLogError> {
    let bad = |c: char| c.is_whitespace() || c == '(' || c == ')';
    if channel.is_empty() || channel.chars().count() > 32 || channel.chars().any(bad) {
        return Err(CanLogError::Channel(channel.to_string()));
    }
    Ok(())
}

/// An open CAN log: its file and writer thread. Dropped, it writes out every frame handed over
/// and closes the file.
pub struct CanLog {
    path: PathBuf,
    tap: CanLogTap,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl CanLog {
    /// Creates (or truncates) `path` and starts the writer; `channel` is the interface name each
    /// line gives (e.g. `can0`, or `sim` for simulated drives).
    pub fn create(path: &Path, channel: &str) -> Result<CanLog, CanLogError> {
        check_channel(channel)?;
        let file =
            std::fs::File::create(path).map_err(|source| CanLogError::Create { path: path.to_path_buf(), source })?;
        let (queue, frames) = sync_channel(QUEUE_FRAMES);
        let counters = Arc::new(Counters::default());
        let writer = Writer {
            path: path.to_path_buf(),
            channel: channel.to_string(),
            out: std::io::BufWriter::with_capacity(1 << 16, file),
            held: Vec::with_capacity(QUEUE_FRAMES),
            line: String::with_capacity(64),
            counters: counters.clone(),
            failed: false,
            dropped_seen: 0,
        };
        let thread = std::thread::Builder::new()
            .name("mprd-can-log".into())
            .spawn(move || writer.serve(frames))
            .map_err(CanLogError::Thread)?;
        Ok(CanLog { path: path.to_path_buf(), tap: CanLogTap { queue, counters }, thread: Some(thread) })
    }

    /// The file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// A tap for a bus.
    pub fn tap(&self) -> CanLogTap {
        self.tap.clone()
    }

    /// Frames written so far.
    pub fn written(&self) -> u64 {
        self.tap.counters.written.load(Ordering::Relaxed)
    }

    /// Frames the queue had no room for so far.
    pub fn dropped(&self) -> u64 {
        self.tap.counters.dropped.load(Ordering::Relaxed)
    }
}

impl Drop for CanLog {
    /// Writes out everything handed over (taps may still be held elsewhere) and closes the file.
    fn drop(&mut self) {
        self.tap.counters.closing.store(true, Ordering::Release);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
        let dropped = self.dropped();
        if dropped > 0 {
            tracing::warn!("CAN log {}: {dropped} frames were dropped (the writer fell behind)", self.path.display());
        }
    }
}

/// The writer thread's state.
struct Writer {
    path: PathBuf,
    channel: String,
    out: std::io::BufWriter<std::fs::File>,
    /// Frames received but not yet written, held back for [`HOLD_BACK_US`].
    held: Vec<Record>,
    line: String,
    counters: Arc<Counters>,
    /// A write failed (reported once); frames are then drained and discarded.
    failed: bool,
    dropped_seen: u64,
}

impl Writer {
    fn serve(mut self, frames: Receiver<Record>) {
        loop {
            // Polled, not woken: a frame handed over never wakes this thread.
            let closing = self.counters.closing.load(Ordering::Acquire);
            let gone = loop {
                match frames.try_recv() {
                    Ok(r) => self.held.push(r),
                    Err(TryRecvError::Empty) => break false,
                    Err(TryRecvError::Disconnected) => break true,
                }
            };
            let last = closing || gone;
            self.write_out(last);
            self.report_drops();
            if last {
                return;
            }
            std::thread::sleep(DRAIN_EVERY);
        }
    }

    /// Writes the held frames older than the newest by [`HOLD_BACK_US`] (all of them if `all`),
    /// in time order, and flushes.
    fn write_out(&mut self, all: bool) {
        if self.held.is_empty() {
            return;
        }
        // Stable: frames with one time stamp keep the order they were handed over in.
        self.held.sort_by_key(|r| r.micros);
        let newest = self.held.last().map_or(0, |r| r.micros);
        let cut = if all { self.held.len() } else { self.held.partition_point(|r| r.micros + HOLD_BACK_US <= newest) };
        let mut written = 0;
        let held = std::mem::take(&mut self.held);
        for r in &held[..cut] {
            if self.failed {
                break;
            }
            self.line.clear();
            format_line(&mut self.line, r.micros, &self.channel, &r.frame);
            if let Err(e) = self.out.write_all(self.line.as_bytes()) {
                self.fail(&e);
            } else {
                written += 1;
            }
        }
        self.held = held;
        self.held.drain(..cut);
        if !self.failed {
            if let Err(e) = self.out.flush() {
                self.fail(&e);
            }
        }
        self.counters.written.fetch_add(written, Ordering::Relaxed);
    }

    fn fail(&mut self, e: &std::io::Error) {
        if !self.failed {
            tracing::error!(
                "CAN log {}: cannot write ({e}): the rest of the bus traffic is not logged",
                self.path.display()
            );
        }
        self.failed = true;
    }

    /// Warns, at most once per drain, when frames were dropped since the last warning.
    fn report_drops(&mut self) {
        let dropped = self.counters.dropped.load(Ordering::Relaxed);
        if dropped > self.dropped_seen {
            tracing::warn!(
                "CAN log {}: {} frames dropped (the queue of {QUEUE_FRAMES} was full)",
                self.path.display(),
                dropped - self.dropped_seen
            );
            self.dropped_seen = dropped;
        }
    }
}

/// Appends the candump line of `frame` at `micros` on `channel` to `line`.
pub fn format_line(line: &mut String, micros: u64, channel: &str, frame: &CanFrame) {
    use std::fmt::Write as _;
    let _ = write!(line, "({}.{:06}) {channel} {:03X}#", micros / 1_000_000, micros % 1_000_000, frame.id());
    for b in frame.data() {
        let _ = write!(line, "{b:02X}");
    }
    line.push('\n');
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(id: u16, data: &[u8]) -> CanFrame {
        CanFrame::new(id, data).expect("valid frame")
    }

    fn temp(tag: &str) -> PathBuf {
        std::env::temp_dir().join(format!("mprd-can-log-{tag}-{}.log", std::process::id()))
    }

    #[test]
    fn a_line_is_candump_dash_l() {
        let mut s = String::new();
        format_line(&mut s, 1_766_389_234_012_345, "can0", &frame(0x18A, &[0x00, 0xE1, 0xF5, 0x05]));
        format_line(&mut s, 7, "sim", &frame(0x080, &[]));
        assert_eq!(s, "(1766389234.012345) can0 18A#00E1F505\n(0.000007) sim 080#\n");
    }

    #[test]
    fn channel_names_that_break_a_line_are_refused() {
        for bad in ["", "can 0", "a(b", "x)", "\tcan0", &"c".repeat(33)] {
            assert!(check_channel(bad).is_err(), "'{bad}'");
        }
        assert!(check_channel("can0").is_ok() && check_channel("sim").is_ok());
        let e = CanLog::create(&temp("bad"), "can 0").err().map(|e| e.to_string()).unwrap_or_default();
        assert!(e.contains("'can 0'"), "{e}");
        let e = CanLog::create(Path::new("/nonexistent/dir/x.log"), "can0").err().map(|e| e.to_string());
        assert!(e.is_some_and(|e| e.contains("/nonexistent/dir/x.log")));
    }

    #[test]
    fn frames_come_out_in_time_order_and_all_of_them_at_close() {
        let path = temp("order");
        let log = CanLog::create(&path, "sim").expect("log");
        let tap = log.tap();
        // A received frame handled after a later one was sent.
        tap.record(2_000_500, frame(0x080, &[]));
        tap.record(2_000_100, frame(0x18A, &[1, 2]));
        for k in 0..1000u64 {
            tap.record(3_000_000 + k * 1000, frame(0x201, &k.to_le_bytes()));
        }
        drop(log);
        let text = std::fs::read_to_string(&path).expect("read");
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines.len(), 1002);
        assert_eq!(lines[0], "(2.000100) sim 18A#0102");
        assert_eq!(lines[1], "(2.000500) sim 080#");
        assert_eq!(lines[1001], "(3.999000) sim 201#E703000000000000");
        // The tap still held: recording after the close costs nothing and writes nothing.
        tap.record(5_000_000, frame(0x080, &[]));
        let _ = std::fs::remove_file(&path);
    }

    #[test]
    fn a_full_queue_drops_and_counts_and_never_waits() {
        // A queue nobody drains: the frames beyond its room are counted, not waited for.
        let (queue, frames) = sync_channel(QUEUE_FRAMES);
        let tap = CanLogTap { queue, counters: Arc::new(Counters::default()) };
        for k in 0..QUEUE_FRAMES as u64 + 10 {
            tap.record(k, frame(0x080, &[]));
        }
        assert_eq!(tap.counters.dropped.load(Ordering::Relaxed), 10);
        assert_eq!(frames.try_iter().count(), QUEUE_FRAMES);
    }

    #[tokio::test(start_paused = true)]
    async fn a_drive_bus_logs_what_it_sends_and_what_it_receives_on_its_clock() {
        use crate::bus::CanBus;
        use crate::client::DriveBus;
        let path = temp("bus");
        let log = CanLog::create(&path, "sim").expect("log");
        let bus = crate::virtual_bus::VirtualBus::new(1_000_000);
        let mut master = DriveBus::new(bus.endpoint());
        let drive = bus.endpoint();
        master.set_log(log.tap());
        tokio::time::sleep(Duration::from_millis(3)).await;
        let sent = master.send(frame(0x080, &[])).await.expect("sent");
        let answered = drive.send(frame(0x181, &[1, 2, 3, 4, 5, 6, 7, 8])).await.expect("answered");
        master.pump_for(tokio::time::Instant::now() + Duration::from_millis(2)).await.expect("pumped");
        drop(log);
        let text = std::fs::read_to_string(&path).expect("read");
        let mut expected = String::new();
        format_line(&mut expected, master.micros_at(sent), "sim", &frame(0x080, &[]));
        format_line(&mut expected, master.micros_at(answered), "sim", &frame(0x181, &[1, 2, 3, 4, 5, 6, 7, 8]));
        assert_eq!(text, expected);
        assert!(master.micros_at(sent) >= 3000, "on the bus's clock: {text}");
        let _ = std::fs::remove_file(&path);
    }
}
