//! AV1 samples (the `av01` sample entry: each sample one temporal unit of OBUs) decoded by rav1d,
//! the Rust port of dav1d, through its dav1d-compatible interface.

use std::mem::MaybeUninit;
use std::ptr::NonNull;

use rav1d::include::dav1d::data::Dav1dData;
use rav1d::include::dav1d::dav1d::{Dav1dContext, Dav1dSettings};
use rav1d::include::dav1d::headers::{
    DAV1D_PIXEL_LAYOUT_I400, DAV1D_PIXEL_LAYOUT_I420, DAV1D_PIXEL_LAYOUT_I422, DAV1D_PIXEL_LAYOUT_I444,
};
use rav1d::include::dav1d::picture::Dav1dPicture;
use rav1d::src::lib::{
    dav1d_close, dav1d_data_create, dav1d_data_unref, dav1d_default_settings, dav1d_get_picture, dav1d_open,
    dav1d_picture_unref, dav1d_send_data,
};

use super::yuv::{Chroma, Planes};

/// dav1d's "try again" (`-EAGAIN`): the decoder wants its pictures taken (or more data) first.
const EAGAIN: i32 = if cfg!(any(
    target_os = "macos",
    target_os = "ios",
    target_os = "freebsd",
    target_os = "openbsd",
    target_os = "netbsd",
    target_os = "dragonfly"
)) {
    -35
} else {
    -11
};

/// An open decoder, closed on drop.
struct Decoder(Option<Dav1dContext>);

impl Decoder {
    fn open() -> Result<Self, String> {
        let mut settings = MaybeUninit::<Dav1dSettings>::uninit();
        let mut context: Option<Dav1dContext> = None;
        // SAFETY: `dav1d_default_settings` writes every field of `settings` before it is read;
        // `dav1d_open` reads the settings and writes the context pointer.
        let result = unsafe {
            dav1d_default_settings(NonNull::new_unchecked(settings.as_mut_ptr()));
            let mut settings = settings.assume_init();
            // Pictures in order, one at a time: frame threads would hold several back.
            settings.max_frame_delay = 1;
            dav1d_open(Some(NonNull::from(&mut context)), Some(NonNull::from(&mut settings)))
        };
        match (result.0, context) {
            (0, Some(c)) => Ok(Self(Some(c))),
            (code, _) => Err(format!("the AV1 decoder did not open (error {code})")),
        }
    }

    /// The next picture, if one is ready, passed to `on_picture`.
    fn take_picture(
        &mut self,
        on_picture: &mut dyn FnMut(Planes) -> Result<(), String>,
    ) -> Result<bool, String> {
        let mut picture = Dav1dPicture::default();
        // SAFETY: the context is open; `picture` is written by the call and released below.
        let result = unsafe { dav1d_get_picture(self.0, Some(NonNull::from(&mut picture))) };
        match result.0 {
            EAGAIN => return Ok(false),
            0 => {}
            code => return Err(format!("the AV1 decoder failed (error {code})")),
        }
        // SAFETY: a returned picture's planes hold `h` rows of `stride` bytes (the chroma planes
        // their subsampled rows) until `dav1d_picture_unref`.
        let outcome = unsafe { with_planes(&picture, on_picture) };
        unsafe { dav1d_picture_unref(Some(NonNull::from(&mut picture))) };
        outcome.map(|()| true)
    }
}

impl Drop for Decoder {
    fn drop(&mut self) {
        // SAFETY: the context came from `dav1d_open` and is closed once.
        unsafe { dav1d_close(Some(NonNull::from(&mut self.0))) };
    }
}

/// The planes of a decoded 8-bit picture.
///
/// # Safety
/// `picture` must be a picture returned by `dav1d_get_picture` and not yet released.
unsafe fn with_planes(
    picture: &Dav1dPicture,
    on_picture: &mut dyn FnMut(Planes) -> Result<(), String>,
) -> Result<(), String> {
    let (width, height) = (picture.p.w as usize, picture.p.h as usize);
    if picture.p.bpc != 8 {
        return Err(format!("{}-bit AV1; only 8-bit video is read", picture.p.bpc));
    }
    let shift = match picture.p.layout {
        DAV1D_PIXEL_LAYOUT_I420 => Some([1, 1]),
        DAV1D_PIXEL_LAYOUT_I422 => Some([1, 0]),
        DAV1D_PIXEL_LAYOUT_I444 => Some([0, 0]),
        DAV1D_PIXEL_LAYOUT_I400 => None,
        other => return Err(format!("AV1 pixel layout {other}")),
    };
    if picture.stride.iter().any(|&s| s < 0) {
        return Err("an AV1 picture with its rows stored bottom up".into());
    }
    let [y_stride, c_stride] = picture.stride.map(|s| s.unsigned_abs());
    let plane = |i: usize, len: usize| -> Result<&[u8], String> {
        let data = picture.data[i].ok_or("a decoded AV1 picture without its planes")?;
        // SAFETY: the caller's contract: the plane holds `len` bytes.
        Ok(unsafe { std::slice::from_raw_parts(data.as_ptr().cast::<u8>(), len) })
    };
    let y = plane(0, y_stride * (height - 1) + width)?;
    let chroma = match shift {
        Some(shift) => {
            let (w, h) =
                ((width + (1 << shift[0]) - 1) >> shift[0], (height + (1 << shift[1]) - 1) >> shift[1]);
            let len = c_stride * (h - 1) + w;
            Some(Chroma { u: plane(1, len)?, v: plane(2, len)?, stride: c_stride, shift })
        }
        None => None,
    };
    on_picture(Planes { width, height, y, y_stride, chroma })
}

/// Decodes `samples` in order and passes each shown picture to `on_picture`, in presentation
/// order. Returns how many pictures there were.
pub fn decode(
    samples: &mut dyn Iterator<Item = Result<Vec<u8>, String>>,
    on_picture: &mut dyn FnMut(Planes) -> Result<(), String>,
) -> Result<usize, String> {
    let mut decoder = Decoder::open()?;
    let mut shown = 0;
    let mut count = |decoder: &mut Decoder| -> Result<usize, String> {
        let mut n = 0;
        while decoder.take_picture(on_picture)? {
            n += 1;
        }
        Ok(n)
    };
    for sample in samples {
        let sample = sample?;
        let mut data = Dav1dData::default();
        // SAFETY: `dav1d_data_create` allocates `sample.len()` bytes owned by `data`, filled
        // here; `dav1d_send_data` consumes them, and `dav1d_data_unref` frees what is left.
        unsafe {
            let buffer = dav1d_data_create(Some(NonNull::from(&mut data)), sample.len());
            if buffer.is_null() {
                return Err("the AV1 decoder could not allocate a sample".into());
            }
            std::ptr::copy_nonoverlapping(sample.as_ptr(), buffer, sample.len());
        }
        let outcome = loop {
            // SAFETY: as above; the context is open.
            let result = unsafe { dav1d_send_data(decoder.0, Some(NonNull::from(&mut data))) };
            match result.0 {
                0 if data.sz == 0 => break Ok(()),
                code @ (0 | EAGAIN) => match count(&mut decoder) {
                    // A refusal with no picture to take would repeat forever.
                    Ok(0) if code == EAGAIN => break Err("the AV1 decoder stalled on a sample".into()),
                    Ok(n) => shown += n,
                    Err(e) => break Err(e),
                },
                code => break Err(format!("the AV1 decoder refused a sample (error {code})")),
            }
        };
        unsafe { dav1d_data_unref(Some(NonNull::from(&mut data))) };
        outcome?;
        shown += count(&mut decoder)?;
    }
    shown += count(&mut decoder)?;
    Ok(shown)
}
