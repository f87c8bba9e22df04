//! Text from outside (file names, header fields) made safe to print: a crafted file name or
//! header must not send escape codes to the terminal that shows a message.

use std::borrow::Cow;
use std::path::Path;

/// `text` with every control character (C0, DEL and C1, the newline too: a message is one
/// line) written as an escape: `\n`, `\t`, `\r`, else `\x1b` or `\u{9b}`.
pub fn escape_controls(text: &str) -> Cow<'_, str> {
    if !text.chars().any(char::is_control) {
        return Cow::Borrowed(text);
    }
    let mut out = String::with_capacity(text.len() + 8);
    for c in text.chars() {
        match c {
            '\n' => out.push_str("\\n"),
            '\t' => out.push_str("\\t"),
            '\r' => out.push_str("\\r"),
            c if (c as u32) < 0x80 && c.is_control() => {
                out.push_str(&format!("\\x{:02x}", c as u32));
            }
            c if c.is_control() => out.push_str(&format!("\\u{{{:x}}}", c as u32)),
            c => out.push(c),
        }
    }
    Cow::Owned(out)
}

/// A path as a message shows it: [`Path::display`] with control characters escaped.
pub fn shown(path: &Path) -> String {
    escape_controls(&path.display().to_string()).into_owned()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn control_characters_are_escaped_and_other_text_kept() {
        assert_eq!(escape_controls("plain é 名"), "plain é 名");
        assert_eq!(
            escape_controls("a\u{1b}[31mred\n\u{9b}"),
            "a\\x1b[31mred\\n\\u{9b}"
        );
        assert_eq!(shown(Path::new("x\u{7}.nrrd")), "x\\x07.nrrd");
    }
}
