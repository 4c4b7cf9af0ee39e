//! [`FakeGigECamera`]: Aravis's simulated GigE Vision camera — the one
//! `arv-fake-gv-camera-0.8` (Debian `aravis-tools`) runs — in this process, showing a picture
//! of ours instead of its diagonal ramp.
//!
//! The stock camera's ramp has no bead in it, so nothing can be tracked on it; with a picture
//! drawn by the twin's renderer (`rig::sim::SyntheticCamera`) the whole GenICam path — GVCP
//! control, GVSP packets on the loopback interface, Aravis's stream, [`super::genicam_camera`]
//! — carries frames a tracker can follow, and the picture can stamp each frame with a time of
//! its own, to show that timestamps come from the camera. For tests and for rehearsing a rig's
//! set-up without its camera.
//!
//! The picture is drawn on the camera's own thread, inside Aravis's fill callback, for the
//! pixel format and ROI the client set (Mono8: a byte per pixel; Mono16: two, little-endian);
//! other formats keep Aravis's ramp.

use std::ffi::c_void;
use std::panic::AssertUnwindSafe;

use aravis::glib::translate::ToGlibPtr;
use aravis::GvFakeCamera;

/// Draws frame `frame_id` of `width` x `height` px into `pixels` (`bytes_per_pixel` 1 for
/// Mono8, 2 for Mono16 little-endian); returns the timestamp to stamp the frame with [ns], or
/// `None` to keep Aravis's (the host's wall clock).
pub type Picture = dyn Fn(u64, u32, u32, usize, &mut [u8]) -> Option<u64> + Send + Sync;

/// A simulated GigE Vision camera listening on one interface (GVCP on UDP port 3956 there).
pub struct FakeGigECamera {
    camera: GvFakeCamera,
    /// Borrowed by the fill callback through a raw pointer: boxed twice so it stays put, and
    /// freed only after the camera is stopped (field order: `camera` drops first).
    _picture: Option<Box<Box<Picture>>>,
}

unsafe extern "C" fn fill(
    buffer: *mut aravis_sys::ArvBuffer,
    data: *mut c_void,
    _exposure_us: u32,
    _gain: u32,
    format: aravis_sys::ArvPixelFormat,
) {
    let bytes_per_pixel = match format {
        aravis_sys::ARV_PIXEL_FORMAT_MONO_8 => 1,
        aravis_sys::ARV_PIXEL_FORMAT_MONO_16 => 2,
        _ => return,
    };
    // SAFETY: `data` is the `Box<Picture>` FakeGigECamera keeps alive while the camera runs;
    // `buffer` is the camera's own, valid during this call. Aravis calls this only after
    // checking that the buffer holds the payload, width x height x bytes per pixel for these
    // formats (arvfakecamera.c, `arv_fake_camera_fill_buffer`); `arv_buffer_get_data` reports
    // the bytes received so far (0 here, before the picture is drawn), not the allocation.
    let picture = unsafe { &*(data as *const Box<Picture>) };
    let (width, height) = unsafe {
        (
            aravis_sys::arv_buffer_get_image_width(buffer),
            aravis_sys::arv_buffer_get_image_height(buffer),
        )
    };
    if width <= 0 || height <= 0 {
        return;
    }
    let ptr = unsafe { aravis_sys::arv_buffer_get_data(buffer, std::ptr::null_mut()) };
    let needed = width as usize * height as usize * bytes_per_pixel;
    if ptr.is_null() {
        return;
    }
    let pixels = unsafe { std::slice::from_raw_parts_mut(ptr, needed) };
    let frame_id = unsafe { aravis_sys::arv_buffer_get_frame_id(buffer) };
    // A panic must not unwind into C: the frame keeps what was drawn so far.
    let stamp = std::panic::catch_unwind(AssertUnwindSafe(|| {
        picture(
            frame_id,
            width as u32,
            height as u32,
            bytes_per_pixel,
            pixels,
        )
    }));
    if let Ok(Some(ns)) = stamp {
        unsafe { aravis_sys::arv_buffer_set_timestamp(buffer, ns) };
    }
}

impl FakeGigECamera {
    /// Start a camera with serial number `serial` on `interface` (a name or an address, e.g.
    /// "127.0.0.1"), showing `picture` (`None`: Aravis's ramp). It answers as
    /// `Aravis-Fake-<serial>` or by the interface's address; `Err` when it cannot listen there
    /// (no such interface, or the port is taken).
    pub fn start(
        interface: &str,
        serial: &str,
        picture: Option<Box<Picture>>,
    ) -> Result<FakeGigECamera, String> {
        let camera = GvFakeCamera::new(Some(interface), Some(serial));
        if !camera.is_running() {
            return Err(format!(
                "Aravis's fake GigE Vision camera cannot listen on {interface}"
            ));
        }
        let picture = picture.map(Box::new);
        if let Some(p) = &picture {
            let fake = camera
                .fake_camera()
                .ok_or("the fake GigE Vision camera has no device")?;
            let data = &**p as *const Box<Picture> as *mut c_void;
            // SAFETY: the callback reads `data` as the `Box<Picture>` kept in `_picture`, which
            // outlives the camera (dropped after it).
            unsafe {
                aravis_sys::arv_fake_camera_set_fill_pattern(
                    fake.to_glib_none().0,
                    Some(fill),
                    data,
                )
            };
        }
        Ok(FakeGigECamera {
            camera,
            _picture: picture,
        })
    }

    /// Still listening.
    pub fn is_running(&self) -> bool {
        self.camera.is_running()
    }
}
