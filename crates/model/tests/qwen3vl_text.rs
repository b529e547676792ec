//! The real Qwen3 tokenizer and the chat templates against HF (`scripts/make_qwen3vl_processor_fixtures.py`):
//! ids of every line of a multilingual corpus (numbers, code, whitespace runs, special tokens)
//! equal HF `tokenizers`' ids; the special tokens sit at Qwen3-VL's ids; Qwen3-VL-Instruct's
//! and Qwen3's templates render as transformers' `apply_chat_template`; and with the images
//! and the video, the whole processor gives Qwen3VLProcessor's `input_ids`.
//!
//! The tokenizer is not committed: `scripts/fetch_qwen_tokenizer.sh` fetches it into
//! `.cache/qwen3-tokenizer/` (or point `QWEN3_TOKENIZER_DIR` at a directory with
//! `tokenizer.json` and `tokenizer_config.json`).

use std::path::{Path, PathBuf};

use image::RgbImage;
use model::qwen3vl::tokenizer::text_lines;
use model::qwen3vl::{
    ChatOptions, ChatTemplate, ImageProcessor, Message, Processor, Tokenizer, Video, VideoProcessor,
};
use serde::Deserialize;

mod common;

fn tokenizer_dir() -> PathBuf {
    let dir = std::env::var_os("QWEN3_TOKENIZER_DIR")
        .map_or_else(|| common::repo().join(".cache/qwen3-tokenizer"), PathBuf::from);
    assert!(
        dir.join("tokenizer.json").is_file() && dir.join("tokenizer_config.json").is_file(),
        "the Qwen3 tokenizer is not in {}: run scripts/fetch_qwen_tokenizer.sh (or set QWEN3_TOKENIZER_DIR)",
        dir.display()
    );
    dir
}

fn tokenizer() -> Tokenizer {
    Tokenizer::from_dir(&tokenizer_dir()).unwrap_or_else(|e| panic!("{e}"))
}

fn processor_fixtures() -> PathBuf {
    common::repo().join("tests/fixtures/qwen3vl-processor")
}

#[test]
fn corpus_ids_equal_hf_tokenizers() {
    let tok = tokenizer();
    let corpus = std::fs::read_to_string(common::repo().join("tests/fixtures/tokenizer-corpus.txt")).unwrap();
    let expected: Vec<Vec<u32>> = serde_json::from_str(
        &std::fs::read_to_string(common::repo().join("tests/fixtures/tokenizer-corpus-ids.json")).unwrap(),
    )
    .unwrap();
    let lines = text_lines(&corpus);
    assert_eq!(lines.len(), expected.len(), "one id list per corpus line");
    for (i, (line, want)) in lines.iter().zip(&expected).enumerate() {
        let got = tok.encode(line).unwrap();
        assert_eq!(&got, want, "line {} {line:?}", i + 1);
        // Decoding gives the line (in NFC, the tokenizer's normaliser), which encodes back.
        let text = tok.decode(&got, false).unwrap();
        if line.is_ascii() {
            assert_eq!(text, *line, "line {} decodes back", i + 1);
        }
        assert_eq!(tok.encode(&text).unwrap(), got, "line {} round trip", i + 1);
    }
}

#[test]
fn special_tokens_sit_at_qwen3_vl_ids() {
    let tok = tokenizer();
    let config: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(tokenizer_dir().join("tokenizer_config.json")).unwrap(),
    )
    .unwrap();
    let added = config["added_tokens_decoder"].as_object().unwrap();
    assert_eq!(added.len(), 26, "151643..=151668");
    for (id, token) in added {
        let content = token["content"].as_str().unwrap();
        assert_eq!(tok.token_id(content), Some(id.parse().unwrap()), "{content}");
        assert_eq!(tok.encode(content).unwrap(), [id.parse::<u32>().unwrap()], "{content} is one token");
    }
    for (token, id) in [
        ("<|endoftext|>", 151643),
        ("<|im_start|>", 151644),
        ("<|im_end|>", 151645),
        ("<|vision_start|>", 151652),
        ("<|vision_end|>", 151653),
        ("<|image_pad|>", 151655),
        ("<|video_pad|>", 151656),
    ] {
        assert_eq!(tok.token_id(token), Some(id), "{token}");
    }
    assert_eq!(tok.vocab_size(), 151669);
    assert_eq!(tok.decode(&[151644, 872, 151645], true).unwrap(), "user");
}

#[derive(Deserialize)]
struct ChatCase {
    name: String,
    template: String,
    messages: Vec<Message>,
    add_generation_prompt: bool,
    add_vision_id: Option<bool>,
    enable_thinking: Option<bool>,
    rendered: String,
    #[serde(default)]
    images: Vec<usize>,
    #[serde(default)]
    video: bool,
    input_ids: Option<Vec<u32>>,
}

fn cases() -> Vec<ChatCase> {
    serde_json::from_str(&std::fs::read_to_string(processor_fixtures().join("chat.json")).unwrap()).unwrap()
}

fn template(name: &str) -> ChatTemplate {
    let path = match name {
        "qwen3vl" => common::repo().join("tests/fixtures/qwen3vl-instruct-chat-template.jinja"),
        "qwen3" => tokenizer_dir().join("tokenizer_config.json"),
        other => panic!("unknown template {other}"),
    };
    ChatTemplate::from_file(&path).unwrap_or_else(|e| panic!("{e}"))
}

fn options(case: &ChatCase) -> ChatOptions {
    ChatOptions {
        add_generation_prompt: case.add_generation_prompt,
        add_vision_id: case.add_vision_id,
        enable_thinking: case.enable_thinking,
    }
}

#[test]
fn chat_templates_render_as_transformers() {
    let cases = cases();
    assert!(cases.iter().filter(|c| c.template == "qwen3vl").count() >= 3);
    for case in &cases {
        let rendered = template(&case.template).render(&case.messages, &options(case)).unwrap();
        assert_eq!(rendered, case.rendered, "{}", case.name);
    }
}

fn png(path: &Path) -> RgbImage {
    image::open(path).unwrap_or_else(|e| panic!("{}: {e}", path.display())).to_rgb8()
}

#[test]
fn processor_input_ids_equal_qwen3vl_processor() {
    let dir = processor_fixtures();
    let processor = Processor {
        image_processor: ImageProcessor::from_file(&dir.join("preprocessor_config.json")).unwrap(),
        video_processor: VideoProcessor::from_file(&dir.join("video_preprocessor_config.json")).unwrap(),
        tokenizer: tokenizer(),
    };
    let images: Vec<RgbImage> = (0..4).map(|i| png(&dir.join(format!("image_{i}.png")))).collect();
    let strip = png(&dir.join("video.png"));
    let (width, height) = (strip.width(), strip.height() / 10);
    let video = Video {
        frames: (0..10)
            .map(|t| image::imageops::crop_imm(&strip, 0, t * height, width, height).to_image())
            .collect(),
        fps: 4.0,
    };
    let mut checked = 0;
    for case in cases().iter().filter(|c| c.input_ids.is_some()) {
        let prompt = template(&case.template).render(&case.messages, &options(case)).unwrap();
        let case_images: Vec<RgbImage> = case.images.iter().map(|&i| images[i].clone()).collect();
        let videos = if case.video { vec![video.clone()] } else { Vec::new() };
        let encoded = processor.encode(&prompt, &case_images, &videos).unwrap();
        assert_eq!(Some(&encoded.input_ids), case.input_ids.as_ref(), "{}", case.name);
        assert_eq!(encoded.images.map_or(0, |p| p.grids.len()), case.images.len(), "{}", case.name);
        assert_eq!(encoded.videos.is_some(), case.video, "{}", case.name);
        checked += 1;
    }
    assert!(checked >= 3);
    // Placeholders and media must agree.
    let e = processor.encode("<|vision_start|><|image_pad|><|vision_end|>", &[], &[]).unwrap_err();
    assert!(e.to_string().contains("1 <|image_pad|> placeholders but 0 images"), "{e}");
}

#[test]
fn load_errors_name_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let e = Tokenizer::from_dir(dir.path()).err().unwrap().to_string();
    assert!(e.contains("tokenizer.json"), "{e}");
    std::fs::write(dir.path().join("tokenizer.json"), "{\"not\": \"a tokenizer\"}").unwrap();
    let e = Tokenizer::from_dir(dir.path()).err().unwrap().to_string();
    assert!(e.contains("tokenizer.json") && e.contains("not a tokenizer.json"), "{e}");
    let path = dir.path().join("chat_template.jinja");
    std::fs::write(&path, "{% for m in messages %}{{ m.role }").unwrap();
    let e = ChatTemplate::from_file(&path).err().unwrap().to_string();
    assert!(e.contains("chat_template.jinja") && e.contains("does not compile"), "{e}");
    std::fs::write(&path, "{{ raise_exception('only user turns') }}").unwrap();
    let e =
        ChatTemplate::from_file(&path).unwrap().render(&[], &ChatOptions::default()).unwrap_err().to_string();
    assert!(e.contains("chat_template.jinja") && e.contains("only user turns"), "{e}");
    let json = dir.path().join("tokenizer_config.json");
    std::fs::write(&json, "{}").unwrap();
    let e = ChatTemplate::from_file(&json).err().unwrap().to_string();
    assert!(e.contains("tokenizer_config.json") && e.contains("chat_template"), "{e}");
}
