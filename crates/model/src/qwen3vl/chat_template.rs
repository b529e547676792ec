//! Chat templates rendered as transformers' `apply_chat_template` renders them: the model's own
//! Jinja template (from `tokenizer_config.json`, `chat_template.json` or a `.jinja` file) in a
//! Jinja engine (`minijinja`) set up like transformers' (`trim_blocks`, `lstrip_blocks`, loop
//! controls, Python's string methods, `raise_exception`).
//!
//! Not carried over: tools and documents (`tools` stays undefined), the tokenizer's special
//! tokens as template variables (`bos_token`, …; Qwen's templates write them literally),
//! `continue_final_message` and assistant-token masks.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use minijinja::{Environment, Error, ErrorKind, Value};
use serde::{Deserialize, Serialize};

use super::error::{InputError, LoadError};

/// One turn of a conversation, in transformers' message format.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Message {
    /// `system`, `user`, `assistant` or `tool`.
    pub role: String,
    pub content: Content,
}

/// A message's content: plain text, or a list of parts.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum Content {
    Text(String),
    Parts(Vec<Part>),
}

/// A content part: `{"type": "text", "text": …}`, `{"type": "image"}` or `{"type": "video"}`.
/// Images and videos are placeholders here; their pixels go to the processor, in order.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "lowercase")]
pub enum Part {
    Text { text: String },
    Image,
    Video,
}

impl Message {
    pub fn text(role: &str, text: &str) -> Self {
        Self { role: role.to_owned(), content: Content::Text(text.to_owned()) }
    }

    pub fn parts(role: &str, parts: Vec<Part>) -> Self {
        Self { role: role.to_owned(), content: Content::Parts(parts) }
    }
}

/// The template's switches. `None` leaves a variable undefined, as transformers does when the
/// keyword is not passed (templates test `is defined`).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ChatOptions {
    /// End with the opening of an assistant turn.
    pub add_generation_prompt: bool,
    /// Qwen-VL: write `Picture n: ` / `Video n: ` before each image / video.
    pub add_vision_id: Option<bool>,
    /// Qwen3: `Some(false)` writes an empty thinking block after the generation prompt.
    pub enable_thinking: Option<bool>,
}

/// A compiled chat template.
pub struct ChatTemplate {
    env: Environment<'static>,
    path: PathBuf,
}

const NAME: &str = "chat_template";

impl ChatTemplate {
    /// Reads a template: the `chat_template` string of a `.json` file (`tokenizer_config.json`,
    /// `chat_template.json`), otherwise the whole file (`chat_template.jinja`).
    pub fn from_file(path: &Path) -> Result<Self, LoadError> {
        let text = std::fs::read_to_string(path).map_err(|e| LoadError::io(path, e))?;
        let source = if path.extension().is_some_and(|e| e == "json") {
            let json: serde_json::Value =
                serde_json::from_str(&text).map_err(|e| LoadError::config(path, e.to_string()))?;
            match json.get("chat_template") {
                Some(serde_json::Value::String(s)) => s.clone(),
                Some(_) => {
                    return Err(LoadError::config(path, "`chat_template`: expected one template (a string)"));
                }
                None => return Err(LoadError::config(path, "key `chat_template` is missing")),
            }
        } else {
            text
        };
        Self::from_source(source, path)
    }

    /// Compiles `source`; `path` names it in errors.
    pub fn from_source(source: String, path: &Path) -> Result<Self, LoadError> {
        let mut env = Environment::new();
        env.set_trim_blocks(true);
        env.set_lstrip_blocks(true);
        env.set_unknown_method_callback(minijinja_contrib::pycompat::unknown_method_callback);
        env.add_function("raise_exception", |message: String| -> Result<Value, Error> {
            Err(Error::new(ErrorKind::InvalidOperation, message))
        });
        env.add_template_owned(NAME, source)
            .map_err(|e| LoadError::config(path, format!("the chat template does not compile: {e:#}")))?;
        Ok(Self { env, path: path.to_owned() })
    }

    /// The prompt text of `messages`.
    pub fn render(&self, messages: &[Message], options: &ChatOptions) -> Result<String, InputError> {
        let mut context: BTreeMap<&str, Value> = BTreeMap::new();
        context.insert("messages", Value::from_serialize(messages));
        context.insert("add_generation_prompt", Value::from(options.add_generation_prompt));
        if let Some(v) = options.add_vision_id {
            context.insert("add_vision_id", Value::from(v));
        }
        if let Some(v) = options.enable_thinking {
            context.insert("enable_thinking", Value::from(v));
        }
        let template = self.env.get_template(NAME).map_err(|e| self.error(&e))?;
        template.render(context).map_err(|e| self.error(&e))
    }

    fn error(&self, e: &Error) -> InputError {
        InputError::text(format!("{}: the chat template fails: {e:#}", self.path.display()))
    }
}
