//! The chat prompts SPAN-Nav is trained and evaluated with (Qwen's chat markup around the frames),
//! shared by the trainer and the planner's users so that both see the same text.

/// The navigation prompt around the frames: `(prefix, suffix)`.
pub fn nav_prompt(instruction: &str) -> (String, String) {
    (
        format!("<|im_start|>user\nYou are a robot. Task: {instruction}\nObservations:"),
        "<|im_end|>\n<|im_start|>assistant\n".to_owned(),
    )
}

/// The QA prompt: `(question before the frames, text after them, answer)`.
pub fn qa_prompt(question: &str, answer: &str) -> (String, String, String) {
    (
        format!("<|im_start|>user\n{question}\n"),
        "<|im_end|>\n<|im_start|>assistant\n".to_owned(),
        format!("{answer}<|im_end|>"),
    )
}
