//! H.264 samples (the `avc1` / `avc3` sample entries: each sample one access unit of
//! length-prefixed NAL units) decoded by OpenH264, compiled from the source the `openh264` crate
//! bundles. OpenH264 reads Annex B byte streams, so the parameter sets of `avcC` and every NAL
//! unit are passed on behind start codes.

use openh264::OpenH264API;
use openh264::decoder::{DecodedYUV, Decoder, DecoderConfig, Flush};
use openh264::formats::YUVSource;

use super::yuv::{Chroma, Planes};

const START_CODE: [u8; 4] = [0, 0, 0, 1];

/// What `avcC` (ISO/IEC 14496-15's AVCDecoderConfigurationRecord) gives: the length of each NAL
/// unit's size field and the parameter sets, as an Annex B stream.
#[derive(Debug)]
struct Config {
    length_size: usize,
    parameter_sets: Vec<u8>,
}

fn read_config(avcc: &[u8]) -> Result<Config, String> {
    let short = || "`avcC` cut short".to_string();
    if avcc.len() < 6 || avcc[0] != 1 {
        return Err("`avcC` is not a version 1 AVC configuration".into());
    }
    let length_size = usize::from(avcc[4] & 3) + 1;
    let mut at = 5;
    let mut parameter_sets = Vec::new();
    // The sequence parameter sets, then the picture parameter sets.
    for mask in [0x1f, 0xff] {
        let count = usize::from(*avcc.get(at).ok_or_else(short)? & mask);
        at += 1;
        for _ in 0..count {
            let len = usize::from(u16::from_be_bytes([
                *avcc.get(at).ok_or_else(short)?,
                *avcc.get(at + 1).ok_or_else(short)?,
            ]));
            let unit = avcc.get(at + 2..at + 2 + len).ok_or_else(short)?;
            parameter_sets.extend_from_slice(&START_CODE);
            parameter_sets.extend_from_slice(unit);
            at += 2 + len;
        }
    }
    Ok(Config { length_size, parameter_sets })
}

/// `sample`'s NAL units behind start codes.
fn annex_b(sample: &[u8], length_size: usize) -> Result<Vec<u8>, String> {
    let mut out = Vec::with_capacity(sample.len() + 16);
    let mut at = 0;
    while at < sample.len() {
        let field = sample.get(at..at + length_size).ok_or("a NAL unit's length cut short")?;
        let len = field.iter().fold(0usize, |n, &b| (n << 8) | usize::from(b));
        let unit = sample
            .get(at + length_size..at + length_size + len)
            .ok_or_else(|| format!("a NAL unit of {len} bytes overruns its sample of {}", sample.len()))?;
        out.extend_from_slice(&START_CODE);
        out.extend_from_slice(unit);
        at += length_size + len;
    }
    Ok(out)
}

fn planes<'a>(picture: &'a DecodedYUV<'a>) -> Planes<'a> {
    let (width, height) = picture.dimensions();
    let (y_stride, c_stride, _) = picture.strides();
    Planes {
        width,
        height,
        y: picture.y(),
        y_stride,
        chroma: Some(Chroma { u: picture.u(), v: picture.v(), stride: c_stride, shift: [1, 1] }),
    }
}

/// Decodes `samples` in order, `avcc` the sample entry's configuration, and passes each picture
/// to `on_picture` in presentation order. Returns how many pictures there were.
pub fn decode(
    avcc: &[u8],
    samples: &mut dyn Iterator<Item = Result<Vec<u8>, String>>,
    on_picture: &mut dyn FnMut(Planes) -> Result<(), String>,
) -> Result<usize, String> {
    let config = read_config(avcc)?;
    // Pictures are taken as the decoder gives them and the rest flushed at the end: flushing
    // after every sample (the crate's default) breaks the decoding of larger streams.
    let config_no_flush = DecoderConfig::new().flush_after_decode(Flush::NoFlush);
    let mut decoder = Decoder::with_api_config(OpenH264API::from_source(), config_no_flush)
        .map_err(|e| format!("the H.264 decoder did not open: {e}"))?;
    let mut shown = 0;
    let mut first = true;
    for sample in samples {
        let mut stream = annex_b(&sample?, config.length_size)?;
        if first {
            stream.splice(0..0, config.parameter_sets.iter().copied());
            first = false;
        }
        if let Some(picture) =
            decoder.decode(&stream).map_err(|e| format!("the H.264 decoder failed: {e}"))?
        {
            on_picture(planes(&picture))?;
            shown += 1;
        }
    }
    for picture in decoder.flush_remaining().map_err(|e| format!("the H.264 decoder failed: {e}"))? {
        on_picture(planes(&picture))?;
        shown += 1;
    }
    Ok(shown)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn avcc_and_length_prefixed_units_become_an_annex_b_stream() {
        // Version 1, profile/compatibility/level, 4-byte lengths; one SPS [0x67, 1], one PPS [0x68].
        let avcc = [1, 0x64, 0, 0x1e, 0xff, 0xe1, 0, 2, 0x67, 1, 1, 0, 1, 0x68];
        let config = read_config(&avcc).unwrap();
        assert_eq!(config.length_size, 4);
        assert_eq!(config.parameter_sets, [0, 0, 0, 1, 0x67, 1, 0, 0, 0, 1, 0x68]);
        let sample = [0, 0, 0, 2, 0x65, 7, 0, 0, 0, 1, 0x06];
        assert_eq!(annex_b(&sample, 4).unwrap(), [0, 0, 0, 1, 0x65, 7, 0, 0, 0, 1, 0x06]);
        let e = annex_b(&[0, 0, 0, 9, 0x65], 4).unwrap_err();
        assert!(e.contains("9 bytes overruns its sample of 5"), "{e}");
        assert!(read_config(&avcc[..9]).unwrap_err().contains("cut short"));
    }
}
