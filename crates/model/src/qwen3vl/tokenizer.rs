//! Qwen's tokenizer: an HF `tokenizer.json` (byte-level BPE, NFC, the Qwen2 pre-tokenizer
//! regex, added special tokens) through the `tokenizers` crate, with the same ids as HF
//! `tokenizers` and transformers.

use std::path::{Path, PathBuf};

use super::error::{InputError, LoadError};

/// A loaded `tokenizer.json`.
pub struct Tokenizer {
    inner: tokenizers::Tokenizer,
    path: PathBuf,
}

impl Tokenizer {
    /// Loads `dir/tokenizer.json`.
    pub fn from_dir(dir: &Path) -> Result<Self, LoadError> {
        Self::from_file(&dir.join("tokenizer.json"))
    }

    pub fn from_file(path: &Path) -> Result<Self, LoadError> {
        let bytes = std::fs::read(path).map_err(|e| LoadError::io(path, e))?;
        let inner = tokenizers::Tokenizer::from_bytes(&bytes)
            .map_err(|e| LoadError::config(path, format!("not a tokenizer.json: {e}")))?;
        Ok(Self { inner, path: path.to_owned() })
    }

    /// Token ids of `text`; special tokens written in the text (`<|im_start|>`,
    /// `<|image_pad|>`, …) become their ids.
    pub fn encode(&self, text: &str) -> Result<Vec<u32>, InputError> {
        let encoding = self
            .inner
            .encode(text, true)
            .map_err(|e| InputError::text(format!("{}: cannot encode the text: {e}", self.path.display())))?;
        Ok(encoding.get_ids().to_vec())
    }

    /// The text of `ids`; special tokens are kept unless `skip_special_tokens`.
    pub fn decode(&self, ids: &[u32], skip_special_tokens: bool) -> Result<String, InputError> {
        self.inner
            .decode(ids, skip_special_tokens)
            .map_err(|e| InputError::text(format!("{}: cannot decode the ids: {e}", self.path.display())))
    }

    /// The id of a token (special or not), if the vocabulary has it.
    pub fn token_id(&self, token: &str) -> Option<u32> {
        self.inner.token_to_id(token)
    }

    /// Vocabulary size including added tokens.
    pub fn vocab_size(&self) -> usize {
        self.inner.get_vocab_size(true)
    }
}

/// A word-level `tokenizer.json` (text split on whitespace and punctuation; `[UNK]`, id 0, for
/// every word not in `words`, which get the ids from 10 up) whose `specials` (token, id) are added
/// special tokens. For tests and experiments that need a tokenizer at chosen ids without
/// training one.
pub fn word_level_json(specials: &[(&str, u32)], words: &[&str]) -> String {
    let added: Vec<serde_json::Value> = specials
        .iter()
        .map(|(t, id)| {
            serde_json::json!({"id": id, "content": t, "single_word": false, "lstrip": false, "rstrip": false,
                "normalized": false, "special": true})
        })
        .collect();
    let mut vocab: serde_json::Map<String, serde_json::Value> =
        specials.iter().map(|(t, id)| ((*t).to_owned(), (*id).into())).collect();
    vocab.insert("[UNK]".into(), 0.into());
    for (i, w) in words.iter().enumerate() {
        vocab.insert((*w).into(), (i + 10).into());
    }
    serde_json::json!({
        "version": "1.0", "truncation": null, "padding": null, "added_tokens": added, "normalizer": null,
        "pre_tokenizer": {"type": "Whitespace"}, "post_processor": null, "decoder": null,
        "model": {"type": "WordLevel", "vocab": vocab, "unk_token": "[UNK]"}
    })
    .to_string()
}

/// The lines of a text file as the `tokenize` example and the fixtures count them: split on
/// `\n` (a `\r` stays in its line), no line after a final `\n`, none at all in an empty text.
pub fn text_lines(text: &str) -> Vec<&str> {
    if text.is_empty() {
        return Vec::new();
    }
    text.strip_suffix('\n').unwrap_or(text).split('\n').collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lines_follow_python_split_without_the_last_empty_piece() {
        assert_eq!(text_lines(""), Vec::<&str>::new());
        assert_eq!(text_lines("\n"), [""]);
        assert_eq!(text_lines("a\r\nb\n\nc"), ["a\r", "b", "", "c"]);
        assert_eq!(text_lines("a\n\n"), ["a", ""]);
    }
}
