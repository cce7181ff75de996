//! Identifier rules shared by fields, robots, landmarks and goals.

/// Longest id accepted, in bytes.
pub const MAX_ID_LEN: usize = 64;

/// An id that breaks the rules; `field` names where it came from.
#[derive(Debug, Clone, PartialEq)]
pub struct IdError {
    pub field: String,
    pub reason: String,
}

/// Ids are 1–64 characters of `[A-Za-z0-9_.-]`, so they are safe in logs and URLs.
pub fn check_id(field: &str, id: &str) -> Result<(), IdError> {
    let reason = if id.is_empty() {
        "must not be empty".to_string()
    } else if id.len() > MAX_ID_LEN {
        format!("is {} bytes long, more than {MAX_ID_LEN}", id.len())
    } else if let Some(c) = id
        .chars()
        .find(|c| !(c.is_ascii_alphanumeric() || matches!(c, '_' | '.' | '-')))
    {
        format!("contains {c:?}; ids use only [A-Za-z0-9_.-]")
    } else {
        return Ok(());
    };
    Err(IdError {
        field: field.to_string(),
        reason,
    })
}

/// Longest prefix of a client's string echoed in an error message, in characters.
pub const ECHO_PREFIX_CHARS: usize = 64;

/// A client's string as error messages echo it: at most `ECHO_PREFIX_CHARS`
/// characters, then "…", so a huge id cannot blow up `grpc-message`.
pub fn clip(s: &str) -> String {
    match s.char_indices().nth(ECHO_PREFIX_CHARS) {
        Some((end, _)) => format!("{}…", &s[..end]),
        None => s.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn accepts_simple_ids_and_rejects_others() {
        assert!(check_id("f", "robot-1.a_b").is_ok());
        assert!(check_id("f", "").is_err());
        assert!(check_id("f", "a b").is_err());
        assert!(check_id("f", &"x".repeat(65)).is_err());
        assert_eq!(check_id("robot_id", "ü").unwrap_err().field, "robot_id");
    }

    #[test]
    fn clip_keeps_short_strings_and_cuts_long_ones() {
        assert_eq!(clip("goal"), "goal");
        let long = "ü".repeat(1000);
        let cut = clip(&long);
        assert_eq!(cut.chars().count(), ECHO_PREFIX_CHARS + 1);
        assert!(cut.ends_with('…'));
        assert_eq!(clip(&"x".repeat(64)), "x".repeat(64));
    }
}
