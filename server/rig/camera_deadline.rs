//! A deadline on the camera (issue 11 item 3): the real-time loop asks a camera thread for each
//! frame and waits at most one loop period plus `loop.frame_deadline_ms`, which stays shorter
//! than the coil firmware's watchdog.
//! A camera that hangs (a USB device that stops delivering, a stream that stalls, the twin's
//! `camera_stall_ms`) then becomes a camera error within the deadline, which the loop turns into
//! a latched fault with the coils zeroed, instead of a tick that blocks with the coils on.
//!
//! While the hung read has not come back, each later frame request fails at once (the loop
//! sleeps a period after a failed read, so it keeps its period); the frame the camera delivers
//! when it recovers is the next one returned.

use std::sync::mpsc::{self, Receiver, RecvTimeoutError, SyncSender, TryRecvError};
use std::time::{Duration, Instant};

use super::{Camera, RigError};
use crate::frame::Frame;

/// The device name in errors.
const DEVICE: &str = "camera";

/// A [`Camera`] read on its own thread, with a deadline on every frame.
pub struct DeadlineCamera {
    requests: SyncSender<()>,
    frames: Receiver<Result<Frame, RigError>>,
    deadline: Duration,
    /// When the request still outstanding was made (`None`: nothing outstanding).
    asked_at: Option<Instant>,
}

impl DeadlineCamera {
    /// Read `inner` on a thread named `camera`, waiting at most `deadline` for each frame;
    /// `on_start` runs first on that thread (the loop gives it its own real-time priority: the
    /// read is on the control path, and the twin's camera steps the world and renders there).
    pub fn new(
        mut inner: Box<dyn Camera>,
        deadline: Duration,
        on_start: impl FnOnce() + Send + 'static,
    ) -> std::io::Result<DeadlineCamera> {
        let (requests, asked) = mpsc::sync_channel::<()>(1);
        let (deliver, frames) = mpsc::sync_channel(1);
        std::thread::Builder::new()
            .name("camera".into())
            .spawn(move || {
                on_start();
                // Ends when the loop drops its end (the camera is then dropped here).
                while asked.recv().is_ok() {
                    if deliver.send(inner.next_frame()).is_err() {
                        break;
                    }
                }
            })?;
        Ok(DeadlineCamera {
            requests,
            frames,
            deadline,
            asked_at: None,
        })
    }

    fn stalled(&self, since: Instant) -> RigError {
        RigError::Timeout {
            device: format!(
                "{DEVICE} (no frame within {} ms, one loop period plus loop.frame_deadline_ms: it has stalled)",
                self.deadline.as_millis()
            ),
            waited_ms: since.elapsed().as_millis() as u64,
        }
    }

    fn gone() -> RigError {
        RigError::Disconnected {
            device: DEVICE.into(),
            reason: "its reading thread ended".into(),
        }
    }
}

impl Camera for DeadlineCamera {
    fn next_frame(&mut self) -> Result<Frame, RigError> {
        let asked_at = match self.asked_at {
            Some(t) => t,
            None => {
                self.requests.send(()).map_err(|_| Self::gone())?;
                let now = Instant::now();
                self.asked_at = Some(now);
                now
            }
        };
        let left = self.deadline.saturating_sub(asked_at.elapsed());
        let answer = if left.is_zero() {
            // Past the deadline already (a stall going on): look, do not wait.
            self.frames.try_recv().map_err(|e| match e {
                TryRecvError::Empty => None,
                TryRecvError::Disconnected => Some(Self::gone()),
            })
        } else {
            self.frames.recv_timeout(left).map_err(|e| match e {
                RecvTimeoutError::Timeout => None,
                RecvTimeoutError::Disconnected => Some(Self::gone()),
            })
        };
        match answer {
            Ok(frame) => {
                self.asked_at = None;
                frame
            }
            Err(None) => Err(self.stalled(asked_at)),
            Err(Some(gone)) => {
                self.asked_at = None;
                Err(gone)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::{Arc, Condvar, Mutex};

    /// A camera that delivers a frame only when the test lets it.
    struct Gated {
        open: Arc<(Mutex<u32>, Condvar)>,
        seq: u64,
    }

    impl Camera for Gated {
        fn next_frame(&mut self) -> Result<Frame, RigError> {
            let (count, ready) = &*self.open;
            let mut n = count.lock().unwrap();
            while *n == 0 {
                n = ready.wait(n).unwrap();
            }
            *n -= 1;
            self.seq += 1;
            let mut f = Frame::filled(4, 4, 0);
            f.seq = self.seq;
            Ok(f)
        }
    }

    fn let_through(open: &Arc<(Mutex<u32>, Condvar)>, n: u32) {
        *open.0.lock().unwrap() += n;
        open.1.notify_all();
    }

    #[test]
    fn a_hung_camera_is_an_error_by_the_deadline_and_its_next_frame_comes_through() {
        let open = Arc::new((Mutex::new(1), Condvar::new()));
        let inner = Gated {
            open: open.clone(),
            seq: 0,
        };
        let mut camera =
            DeadlineCamera::new(Box::new(inner), Duration::from_millis(50), || {}).unwrap();
        assert_eq!(camera.next_frame().unwrap().seq, 1);
        // The camera hangs: the read fails once the deadline has passed, and again (at once)
        // while it still hangs.
        for _ in 0..3 {
            let err = camera.next_frame().unwrap_err();
            assert_eq!(err.kind(), crate::rig::RigErrorKind::Timeout, "{err}");
            assert!(err.to_string().contains("within 50 ms"), "{err}");
        }
        // It recovers: the frame it was asked for is the next one returned.
        let_through(&open, 1);
        let frame = loop {
            match camera.next_frame() {
                Ok(f) => break f,
                Err(e) => assert_eq!(e.kind(), crate::rig::RigErrorKind::Timeout),
            }
        };
        assert_eq!(frame.seq, 2);
        let_through(&open, 1);
        assert_eq!(camera.next_frame().unwrap().seq, 3);
    }

    #[test]
    fn a_camera_error_passes_through_unchanged() {
        struct Broken;
        impl Camera for Broken {
            fn next_frame(&mut self) -> Result<Frame, RigError> {
                Err(RigError::Disconnected {
                    device: "test camera".into(),
                    reason: "unplugged".into(),
                })
            }
        }
        let mut camera =
            DeadlineCamera::new(Box::new(Broken), Duration::from_secs(60), || {}).unwrap();
        let err = camera.next_frame().unwrap_err();
        assert!(err.to_string().contains("unplugged"), "{err}");
    }
}
