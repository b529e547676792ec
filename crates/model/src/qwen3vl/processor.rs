//! The whole input side, as transformers' `Qwen3VLProcessor`: each `<|image_pad|>` of a prompt
//! becomes one pad token per merged patch (`t·h·w / merge²`); each video (written
//! `<|vision_start|><|video_pad|><|vision_end|>` by the chat template) becomes, per temporal
//! patch, `<{t:.1} seconds>` then `<|vision_start|>`, `h·w / merge²` × `<|video_pad|>` and
//! `<|vision_end|>`; the text is tokenized with special tokens recognised; images and videos
//! become `pixel_values`.

use image::RgbImage;

use super::error::InputError;
use super::preprocess::{ImageProcessor, PixelValues};
use super::tokenizer::Tokenizer;
use super::video::{ProcessedVideo, Video, VideoProcessor};

pub const IMAGE_PAD: &str = "<|image_pad|>";
pub const VIDEO_PAD: &str = "<|video_pad|>";
pub const VISION_START: &str = "<|vision_start|>";
pub const VISION_END: &str = "<|vision_end|>";

/// What one video puts into the prompt: its grid `[t, h, w]` and one timestamp per `t`.
#[derive(Debug, Clone, PartialEq)]
pub struct VideoPlaceholder<'a> {
    pub grid: [usize; 3],
    pub timestamps: &'a [f64],
}

/// `text` with its image and video placeholders expanded, in order. The number of
/// placeholders must equal the number of images and of videos.
pub fn expand_placeholders(
    text: &str,
    image_grids: &[[usize; 3]],
    image_merge: usize,
    videos: &[VideoPlaceholder<'_>],
    video_merge: usize,
) -> Result<String, InputError> {
    // The template wraps each video; the expansion wraps each of its frame groups instead.
    let wrapped = format!("{VISION_START}{VIDEO_PAD}{VISION_END}");
    let text = if videos.is_empty() { text.to_owned() } else { text.replace(&wrapped, VIDEO_PAD) };
    for (token, found, given, what) in [
        (IMAGE_PAD, text.matches(IMAGE_PAD).count(), image_grids.len(), "images"),
        (VIDEO_PAD, text.matches(VIDEO_PAD).count(), videos.len(), "videos"),
    ] {
        if found != given {
            return Err(InputError::tokens(format!(
                "the prompt has {found} {token} placeholders but {given} {what} are given"
            )));
        }
    }
    let (mut images, mut videos) = (image_grids.iter(), videos.iter());
    let mut out = String::with_capacity(text.len());
    let mut rest = text.as_str();
    loop {
        let next = [(IMAGE_PAD, rest.find(IMAGE_PAD)), (VIDEO_PAD, rest.find(VIDEO_PAD))]
            .into_iter()
            .filter_map(|(token, at)| at.map(|at| (at, token)))
            .min();
        let Some((at, token)) = next else { break };
        out.push_str(&rest[..at]);
        rest = &rest[at + token.len()..];
        if token == IMAGE_PAD {
            let [t, h, w] = *images.next().expect("counted above");
            out.push_str(&IMAGE_PAD.repeat(t * h * w / (image_merge * image_merge)));
        } else {
            let video = videos.next().expect("counted above");
            let [t, h, w] = video.grid;
            if video.timestamps.len() != t {
                return Err(InputError::video(format!(
                    "a video of {t} temporal patches has {} timestamps",
                    video.timestamps.len()
                )));
            }
            let frame = format!(
                "{VISION_START}{}{VISION_END}",
                VIDEO_PAD.repeat(h * w / (video_merge * video_merge))
            );
            for seconds in video.timestamps {
                out.push_str(&format!("<{seconds:.1} seconds>"));
                out.push_str(&frame);
            }
        }
    }
    out.push_str(rest);
    Ok(out)
}

/// Image processor, video processor and tokenizer together.
pub struct Processor {
    pub image_processor: ImageProcessor,
    pub video_processor: VideoProcessor,
    pub tokenizer: Tokenizer,
}

/// A processed prompt: token ids and the patches of its images and videos (`None` when there
/// are none).
#[derive(Debug, Clone, PartialEq)]
pub struct Encoded {
    pub input_ids: Vec<u32>,
    pub images: Option<PixelValues>,
    pub videos: Option<PixelValues>,
}

impl Processor {
    /// Preprocesses `images` and `videos`, expands their placeholders in `prompt` (a rendered
    /// chat template, say) and tokenizes it.
    pub fn encode(&self, prompt: &str, images: &[RgbImage], videos: &[Video]) -> Result<Encoded, InputError> {
        let image_values =
            (!images.is_empty()).then(|| self.image_processor.preprocess(images)).transpose()?;
        let processed: Vec<ProcessedVideo> = videos
            .iter()
            .enumerate()
            .map(|(i, v)| {
                self.video_processor.preprocess(v).map_err(|e| InputError::video(format!("video {i}: {e}")))
            })
            .collect::<Result<_, _>>()?;
        let placeholders: Vec<VideoPlaceholder<'_>> = processed
            .iter()
            .map(|v| VideoPlaceholder { grid: v.pixel_values.grids[0], timestamps: &v.timestamps })
            .collect();
        let text = expand_placeholders(
            prompt,
            image_values.as_ref().map_or(&[][..], |p| &p.grids[..]),
            self.image_processor.config.merge_size,
            &placeholders,
            self.video_processor.config.merge_size,
        )?;
        let video_values = processed.into_iter().map(|v| v.pixel_values).reduce(|mut all, next| {
            all.values.extend(next.values);
            all.grids.extend(next.grids);
            all
        });
        Ok(Encoded { input_ids: self.tokenizer.encode(&text)?, images: image_values, videos: video_values })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn images_and_videos_expand_in_order_and_counts_must_match() {
        let text =
            "a<|vision_start|><|image_pad|><|vision_end|>b<|vision_start|><|video_pad|><|vision_end|>c";
        let stamps = [0.25, 1.0];
        let video = VideoPlaceholder { grid: [2, 2, 4], timestamps: &stamps };
        let out = expand_placeholders(text, &[[1, 4, 2]], 2, std::slice::from_ref(&video), 2).unwrap();
        let frame = "<|vision_start|><|video_pad|><|video_pad|><|vision_end|>";
        let expected = format!(
            "a<|vision_start|><|image_pad|><|image_pad|><|vision_end|>b<0.2 seconds>{frame}<1.0 seconds>{frame}c"
        );
        assert_eq!(out, expected);
        assert!(expand_placeholders(text, &[], 2, &[video], 2).is_err());
        assert!(expand_placeholders("<|image_pad|>", &[[1, 2, 2], [1, 2, 2]], 2, &[], 2).is_err());
    }
}
