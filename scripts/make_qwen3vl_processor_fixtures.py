#!/usr/bin/env python3
"""Reference fixtures for Qwen3-VL's input side in crates/model (preprocessing, tokenizer, chat
template), made with HF transformers and tokenizers.

  pip install torch torchvision transformers tokenizers safetensors pillow
  scripts/fetch_qwen_tokenizer.sh
  python3 scripts/make_qwen3vl_processor_fixtures.py

It writes, under tests/fixtures/qwen3vl-processor/:
  preprocessor_config.json, video_preprocessor_config.json   small processor configs (patch 8)
  image_0.png .. image_3.png   deterministic RGB images: downscaled, upscaled, unchanged, and
                               one only resized in height (banker's rounding in smart_resize)
  video.png                    a 10-frame clip (frames stacked top to bottom), played at 4 fps
  expected.safetensors         transformers' outputs (see the README next to them)
  chat.json                    conversations, transformers' apply_chat_template renderings and
                               the processor's input_ids for them with the images and the video
and tests/fixtures/tokenizer-corpus-ids.json: HF tokenizers' ids for each line of
tests/fixtures/tokenizer-corpus.txt on the real Qwen3 tokenizer.

The image processor is the one AutoImageProcessor gives for Qwen3-VL when torchvision is
installed (Qwen2VLImageProcessor, torchvision backend); the video processor is
Qwen3VLVideoProcessor. The Rust tests read these files; they never run Python.
"""
import json
import os
import unicodedata

import numpy as np
import torch
import transformers
from PIL import Image
from safetensors.torch import save_file
from tokenizers import Tokenizer
from transformers import AutoTokenizer, Qwen3VLProcessor
from transformers.models.qwen2_vl.image_processing_pil_qwen2_vl import Qwen2VLImageProcessorPil
from transformers.models.qwen2_vl.image_processing_qwen2_vl import Qwen2VLImageProcessor
from transformers.models.qwen3_vl.video_processing_qwen3_vl import Qwen3VLVideoProcessor

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
FIXTURES = os.path.join(ROOT, "tests", "fixtures")
OUT = os.path.join(FIXTURES, "qwen3vl-processor")
TOKENIZER = os.path.join(ROOT, ".cache", "qwen3-tokenizer")
TEMPLATE = os.path.join(FIXTURES, "qwen3vl-instruct-chat-template.jinja")

IMAGE_CONFIG = {
    "size": {"shortest_edge": 1024, "longest_edge": 2304},
    "patch_size": 8,
    "temporal_patch_size": 2,
    "merge_size": 2,
    # Per-channel values (OpenAI CLIP's) so that channel order shows.
    "image_mean": [0.48145466, 0.4578275, 0.40821073],
    "image_std": [0.26862954, 0.26130258, 0.27577711],
    "processor_class": "Qwen3VLProcessor",
    "image_processor_type": "Qwen2VLImageProcessorFast",
}
VIDEO_CONFIG = {
    "size": {"shortest_edge": 2048, "longest_edge": 12288},
    "patch_size": 8,
    "temporal_patch_size": 2,
    "merge_size": 2,
    "image_mean": [0.5, 0.5, 0.5],
    "image_std": [0.5, 0.5, 0.5],
    "fps": 2,
    "min_frames": 4,
    "max_frames": 768,
    "do_sample_frames": True,
    "processor_class": "Qwen3VLProcessor",
    "video_processor_type": "Qwen3VLVideoProcessor",
}
# Qwen3-VL-2B's released preprocessor_config.json (components-spec §3.1): grids only.
REAL_IMAGE_CONFIG = {
    "size": {"shortest_edge": 65536, "longest_edge": 16777216},
    "patch_size": 16, "temporal_patch_size": 2, "merge_size": 2,
    "image_mean": [0.5, 0.5, 0.5], "image_std": [0.5, 0.5, 0.5],
}
# (height, width) of the test images.
IMAGE_SIZES = [(80, 100), (20, 27), (48, 32), (40, 48)]
VIDEO_FRAMES, VIDEO_SIZE, VIDEO_FPS = 10, (30, 44), 4.0


def picture(height, width, seed):
    """Smooth gradients plus noise and a few hard edges: exercises the filter's rounding."""
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:height, 0:width].astype(np.float64)
    base = np.stack([255 * x / max(width - 1, 1), 255 * y / max(height - 1, 1),
                     127.5 + 127.5 * np.sin((x + 2 * y) / 5.0)], axis=-1)
    base[(x // 7 + y // 5) % 2 == 0] *= 0.35
    noisy = base + rng.normal(0, 25, base.shape)
    return np.clip(np.rint(noisy), 0, 255).astype(np.uint8)


def conversations():
    """(name, template, messages, kwargs, media): media says which images / video the
    processor gets for the input_ids (None: render only)."""
    return [
        ("vl_system_image", "qwen3vl", [
            {"role": "system", "content": "You are a navigation assistant."},
            {"role": "user", "content": [{"type": "image"}, {"type": "text", "text": "Where is the door?"}]},
        ], {"add_generation_prompt": True}, {"images": [0]}),
        ("vl_two_images_video_multiturn", "qwen3vl", [
            {"role": "user", "content": [
                {"type": "text", "text": "Compare "}, {"type": "image"}, {"type": "text", "text": " and "},
                {"type": "image"}, {"type": "text", "text": "."}]},
            {"role": "assistant", "content": "The second one is darker."},
            {"role": "user", "content": [{"type": "video"}, {"type": "text", "text": "What happens here?\nBe brief."}]},
        ], {"add_generation_prompt": True, "add_vision_id": True}, {"images": [1, 2], "video": True}),
        ("vl_text_only_no_prompt", "qwen3vl", [
            {"role": "system", "content": [{"type": "text", "text": "Be exact."}]},
            {"role": "user", "content": "Go to the kitchen, then stop."},
            {"role": "assistant", "content": [{"type": "text", "text": "Turning left."}]},
        ], {"add_generation_prompt": False}, {}),
        ("vl_image_last", "qwen3vl", [
            {"role": "user", "content": [{"type": "text", "text": "Describe:"}, {"type": "image"}]},
        ], {"add_generation_prompt": True}, {"images": [3]}),
        # Qwen3's text template from tokenizer_config.json: thinking, Python string methods.
        ("qwen3_text_thinking", "qwen3", [
            {"role": "system", "content": "You are Qwen."},
            {"role": "user", "content": "What is 2+2?"},
            {"role": "assistant", "content": "<think>\nadd them\n</think>\n\n4"},
            {"role": "user", "content": "And 3+3?"},
        ], {"add_generation_prompt": True, "enable_thinking": False}, None),
        ("qwen3_text_no_prompt", "qwen3", [
            {"role": "user", "content": "Hi"},
            {"role": "assistant", "content": "Hello! How can I help?"},
        ], {"add_generation_prompt": False}, None),
    ]


def main():
    os.makedirs(OUT, exist_ok=True)
    for name, config in [("preprocessor_config.json", IMAGE_CONFIG),
                         ("video_preprocessor_config.json", VIDEO_CONFIG)]:
        with open(os.path.join(OUT, name), "w") as f:
            json.dump(config, f, indent=2)
            f.write("\n")

    images = [picture(h, w, seed) for seed, (h, w) in enumerate(IMAGE_SIZES)]
    for i, image in enumerate(images):
        Image.fromarray(image).save(os.path.join(OUT, f"image_{i}.png"))
    frames = np.stack([picture(*VIDEO_SIZE, 100 + t) for t in range(VIDEO_FRAMES)])
    Image.fromarray(frames.reshape(-1, VIDEO_SIZE[1], 3)).save(os.path.join(OUT, "video.png"))
    # Read back what the Rust tests read.
    pil_images = [Image.open(os.path.join(OUT, f"image_{i}.png")).convert("RGB") for i in range(len(images))]
    metadata = {"total_num_frames": VIDEO_FRAMES, "fps": VIDEO_FPS, "frames_indices": list(range(VIDEO_FRAMES))}

    image_processor = Qwen2VLImageProcessor(**IMAGE_CONFIG)
    video_processor = Qwen3VLVideoProcessor(**VIDEO_CONFIG)
    image_out = image_processor(images=pil_images, return_tensors="pt")
    pil_out = Qwen2VLImageProcessorPil(**IMAGE_CONFIG)(images=pil_images, return_tensors="pt")
    backend_gap = (image_out["pixel_values"] - pil_out["pixel_values"]).abs().max().item()
    video_out = video_processor(videos=[frames], video_metadata=[metadata], return_metadata=True,
                                cap_pixels_per_frame=False, return_tensors="pt")
    sampled = video_out["video_metadata"][0].frames_indices
    real_grids = [Qwen2VLImageProcessor(**REAL_IMAGE_CONFIG)(images=[im], return_tensors="pt")["image_grid_thw"]
                  for im in pil_images]
    save_file({
        "pixel_values": image_out["pixel_values"].float().contiguous(),
        "image_grid_thw": image_out["image_grid_thw"].to(torch.int64).contiguous(),
        "pixel_values_videos": video_out["pixel_values_videos"].float().contiguous(),
        "video_grid_thw": video_out["video_grid_thw"].to(torch.int64).contiguous(),
        "video_frame_indices": torch.tensor(list(sampled), dtype=torch.int64),
        "real_config_image_grid_thw": torch.cat(real_grids).to(torch.int64).contiguous(),
    }, os.path.join(OUT, "expected.safetensors"))

    # Tokenizer reference ids: HF tokenizers on each line (special tokens recognised).
    tokenizer_file = os.path.join(TOKENIZER, "tokenizer.json")
    hf = Tokenizer.from_file(tokenizer_file)
    auto = AutoTokenizer.from_pretrained(TOKENIZER)
    with open(os.path.join(FIXTURES, "tokenizer-corpus.txt"), encoding="utf-8", newline="") as f:
        text = f.read()
    lines = text.split("\n")
    if lines and lines[-1] == "":
        lines.pop()
    ids = [hf.encode(line).ids for line in lines]
    assert ids == [auto.encode(line) for line in lines], "tokenizers and transformers disagree"
    # The tokenizer normalises to NFC, so decoding gives the NFC form of each line.
    nfc = [unicodedata.normalize("NFC", line) for line in lines]
    assert [hf.decode(i, skip_special_tokens=False) for i in ids] == nfc, "decode does not round-trip"
    with open(os.path.join(FIXTURES, "tokenizer-corpus-ids.json"), "w") as f:
        f.write("[\n" + ",\n".join(json.dumps(row) for row in ids) + "\n]\n")

    # Chat templates: transformers' rendering, then the processor's ids with the media.
    with open(TEMPLATE, encoding="utf-8") as f:
        vl_template = f.read()
    processor = Qwen3VLProcessor(image_processor=image_processor, tokenizer=auto, video_processor=video_processor,
                                 chat_template=vl_template)
    cases = []
    for name, template, messages, kwargs, media in conversations():
        if template == "qwen3vl":
            rendered = processor.apply_chat_template(messages, tokenize=False, **kwargs)
        else:
            rendered = auto.apply_chat_template(messages, tokenize=False, **kwargs)
        case = {"name": name, "template": template, "messages": messages, **kwargs, "rendered": rendered}
        if media is not None:
            inputs = {"text": [rendered], "return_tensors": "np"}
            if media.get("images"):
                inputs["images"] = [pil_images[i] for i in media["images"]]
            if media.get("video"):
                inputs.update(videos=[frames], video_metadata=[metadata], cap_pixels_per_frame=False)
            out = processor(**inputs)
            case.update(images=media.get("images", []), video=bool(media.get("video")),
                        input_ids=out["input_ids"][0].tolist())
        cases.append(case)
    with open(os.path.join(OUT, "chat.json"), "w", encoding="utf-8") as f:
        json.dump(cases, f, indent=1, ensure_ascii=False)
        f.write("\n")

    with open(os.path.join(OUT, "README.md"), "w") as f:
        f.write(
            "# Qwen3-VL processor fixtures\n\n"
            f"Made by `scripts/make_qwen3vl_processor_fixtures.py` with transformers {transformers.__version__}, "
            f"torch {torch.__version__} and tokenizers {__import__('tokenizers').__version__}; regenerate with "
            "the script, do not edit.\n\n"
            "- `preprocessor_config.json`, `video_preprocessor_config.json`: small processor configs (patch 8, "
            "merge 2; CLIP mean / std for images so that the channel order shows).\n"
            "- `image_0.png` .. `image_3.png`: 80×100 (downscaled), 20×27 (upscaled), 48×32 (unchanged), "
            "40×48 (height only: smart_resize's banker's rounding of 2.5).\n"
            f"- `video.png`: {VIDEO_FRAMES} frames of {VIDEO_SIZE[0]}×{VIDEO_SIZE[1]} stacked top to bottom, "
            f"played at {VIDEO_FPS:g} fps; the video processor samples {len(sampled)} of them at 2 fps.\n"
            "- `expected.safetensors`: `pixel_values` [N, 384] and `image_grid_thw` [4, 3] of "
            "Qwen2VLImageProcessor (torchvision backend) on the four images; `pixel_values_videos` and "
            "`video_grid_thw` of Qwen3VLVideoProcessor on the clip; `video_frame_indices` (the sampled frames); "
            "`real_config_image_grid_thw`: the grids under Qwen3-VL-2B's released config.\n"
            "- `chat.json`: conversations with transformers' `apply_chat_template` output (Qwen3-VL-Instruct's "
            "template, `../qwen3vl-instruct-chat-template.jinja`, and Qwen3's text template from the real "
            "`tokenizer_config.json`), and for the Qwen3-VL ones Qwen3VLProcessor's `input_ids` with their "
            "images (by index) and the video.\n\n"
            f"The PIL backend (Qwen2VLImageProcessorPil) gives `pixel_values` up to {backend_gap:.4f} away "
            "from the torchvision backend on these images (PIL and PyTorch round their fixed-point filter "
            "weights differently); the Rust port follows the torchvision backend.\n")
    print(f"images {list(image_out['image_grid_thw'].tolist())}, video {video_out['video_grid_thw'].tolist()} "
          f"frames {list(sampled)}, PIL vs torchvision {backend_gap}, corpus {len(lines)} lines, {len(cases)} chats")


if __name__ == "__main__":
    main()
