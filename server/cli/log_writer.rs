//! Log lines go to stderr through a bounded queue and one writer thread (issue 24 item 7).
//!
//! Why: a log line written straight to stderr waits when whoever reads stderr stops reading
//! (a full pipe, a stalled terminal or journal). That wait would land in whatever thread logs:
//! an HTTP worker, the lease watchdog, the signal thread on its way to the exit. Here only the
//! writer thread waits; everybody else puts the line in the queue and goes on. A line that
//! finds the queue full is dropped and counted, and the next line that gets through says how
//! many were lost, so a gap in the log is never silent.

use std::io::Write;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::mpsc::{sync_channel, SyncSender, TrySendError};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

/// Lines the queue holds before it drops (a few seconds of a busy server's log).
const QUEUE_LINES: usize = 4096;

struct Queue {
    lines: SyncSender<Vec<u8>>,
    /// Lines queued and not yet written.
    pending: AtomicUsize,
    /// Lines dropped since the last one that got through.
    dropped: AtomicU64,
}

static QUEUE: OnceLock<Queue> = OnceLock::new();

fn queue() -> &'static Queue {
    QUEUE.get_or_init(|| {
        let (tx, rx) = sync_channel::<Vec<u8>>(QUEUE_LINES);
        let started = std::thread::Builder::new()
            .name("log-writer".into())
            .spawn(move || {
                // SIGINT and SIGTERM are the signal thread's (stop_signals), whenever this
                // thread starts.
                #[cfg(unix)]
                block_stop_signals();
                let q = queue();
                for line in rx {
                    let mut err = std::io::stderr().lock();
                    let _ = err.write_all(&line);
                    let _ = err.flush();
                    q.pending.fetch_sub(1, Ordering::AcqRel);
                }
            });
        if started.is_err() {
            // No thread: lines sent are never written; `line` then counts them as dropped.
            eprintln!("cannot start the log writer thread: log lines will be dropped");
        }
        Queue {
            lines: tx,
            pending: AtomicUsize::new(0),
            dropped: AtomicU64::new(0),
        }
    })
}

#[cfg(unix)]
fn block_stop_signals() {
    // SAFETY: the set is initialised by sigemptyset before use; a null old-set is allowed.
    unsafe {
        let mut set: libc::sigset_t = std::mem::zeroed();
        libc::sigemptyset(&mut set);
        libc::sigaddset(&mut set, libc::SIGINT);
        libc::sigaddset(&mut set, libc::SIGTERM);
        libc::pthread_sigmask(libc::SIG_BLOCK, &set, std::ptr::null_mut());
    }
}

/// Queue `bytes` (one or more whole lines) for stderr; never waits for the writer.
pub fn line(bytes: Vec<u8>) {
    let q = queue();
    let mut bytes = bytes;
    let lost = q.dropped.swap(0, Ordering::AcqRel);
    if lost > 0 {
        let mut with_note =
            format!("({lost} log lines dropped: stderr was not read)\n").into_bytes();
        with_note.extend_from_slice(&bytes);
        bytes = with_note;
    }
    q.pending.fetch_add(1, Ordering::AcqRel);
    if let Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) = q.lines.try_send(bytes) {
        q.pending.fetch_sub(1, Ordering::AcqRel);
        q.dropped.fetch_add(1 + lost, Ordering::AcqRel);
    }
}

/// Queue one message as a line of its own.
pub fn message(text: &str) {
    let mut bytes = text.as_bytes().to_vec();
    bytes.push(b'\n');
    line(bytes);
}

/// Wait until every queued line is written, at most `timeout`; whether it all was.
pub fn drain(timeout: Duration) -> bool {
    let Some(q) = QUEUE.get() else {
        return true;
    };
    let until = Instant::now() + timeout;
    while q.pending.load(Ordering::Acquire) > 0 {
        if Instant::now() >= until {
            return false;
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    true
}

/// `tracing_subscriber`'s writer: each event is collected whole, then queued as one line.
#[derive(Clone, Copy, Default)]
pub struct LossyStderr;

/// One event's bytes, queued when the formatter is done with it.
pub struct EventLine(Vec<u8>);

impl Write for EventLine {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.0.extend_from_slice(buf);
        Ok(buf.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

impl Drop for EventLine {
    fn drop(&mut self) {
        if !self.0.is_empty() {
            line(std::mem::take(&mut self.0));
        }
    }
}

impl<'a> tracing_subscriber::fmt::MakeWriter<'a> for LossyStderr {
    type Writer = EventLine;
    fn make_writer(&'a self) -> EventLine {
        EventLine(Vec::with_capacity(160))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_event_is_queued_whole_and_drained() {
        let mut event = LossyStderr.make_writer_for_test();
        event.write_all(b"part one, ").unwrap();
        event.write_all(b"part two\n").unwrap();
        drop(event);
        assert!(
            drain(Duration::from_secs(30)),
            "the writer thread wrote the queue"
        );
        assert_eq!(queue().pending.load(Ordering::Acquire), 0);
    }

    impl LossyStderr {
        fn make_writer_for_test(&self) -> EventLine {
            tracing_subscriber::fmt::MakeWriter::make_writer(self)
        }
    }
}
