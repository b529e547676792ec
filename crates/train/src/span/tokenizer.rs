//! The embedded default's tokenizer: a byte-level BPE trained with the `tokenizers` crate on the
//! dataset's instructions, questions and answers, with the chat and vision special tokens
//! Qwen3-VL uses (by name; their ids are the first ones of this vocabulary).

use std::path::Path;

use anyhow::{Result, anyhow};
use tokenizers::models::bpe::{BPE, BpeTrainerBuilder};
use tokenizers::pre_tokenizers::byte_level::ByteLevel;
use tokenizers::{AddedToken, TokenizerBuilder};

use crate::config::TokenizerConfig;

/// The special tokens, in id order.
pub const SPECIAL_TOKENS: [&str; 7] = [
    "<|endoftext|>",
    "<|im_start|>",
    "<|im_end|>",
    "<|vision_start|>",
    "<|vision_end|>",
    "<|image_pad|>",
    "<|video_pad|>",
];

/// Trains the BPE on `texts` and writes `tokenizer.json` to `path`.
pub fn train_tokenizer(texts: &[String], config: &TokenizerConfig, path: &Path) -> Result<()> {
    let specials: Vec<AddedToken> = SPECIAL_TOKENS.iter().map(|t| AddedToken::from(*t, true)).collect();
    let mut trainer = BpeTrainerBuilder::new()
        .vocab_size(config.vocab_size)
        .min_frequency(config.min_frequency)
        .special_tokens(specials)
        .initial_alphabet(ByteLevel::alphabet().into_iter().collect())
        .show_progress(false)
        .build();
    let mut tokenizer = TokenizerBuilder::new()
        .with_model(BPE::default())
        .with_normalizer(None::<tokenizers::NormalizerWrapper>)
        .with_pre_tokenizer(Some(ByteLevel::new(false, true, true)))
        .with_post_processor(None::<tokenizers::PostProcessorWrapper>)
        .with_decoder(Some(ByteLevel::default()))
        .build()
        .map_err(|e| anyhow!("cannot build the tokenizer: {e}"))?;
    tokenizer.train(&mut trainer, texts.iter()).map_err(|e| anyhow!("cannot train the tokenizer: {e}"))?;
    let text = tokenizer.to_string(true).map_err(|e| anyhow!("cannot serialise the tokenizer: {e}"))?;
    crate::run_dir::write_atomic(path, text.as_bytes())
}
