//! Logging setup: `tracing` with RUST_LOG filters, as text or JSON lines, coloured
//! only where that helps (a terminal, unless NO_COLOR is set or --color says otherwise).

use std::io::IsTerminal;
use tracing_subscriber::EnvFilter;

/// How log lines are written to stderr.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum LogFormat {
    /// Human-readable lines.
    Text,
    /// One JSON object per line (never coloured).
    Json,
}

/// Whether text log lines carry ANSI colours.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum ColorChoice {
    /// Colour when stderr is a terminal and NO_COLOR is unset or empty.
    #[default]
    Auto,
    /// Always colour (also into files and pipes).
    Always,
    /// Never colour.
    Never,
}

/// Decides colour: `no_color` is the value of NO_COLOR (any non-empty value turns
/// colour off under `auto`, see no-color.org), `terminal` whether stderr is one.
pub fn use_color(choice: ColorChoice, no_color: Option<&str>, terminal: bool) -> bool {
    match choice {
        ColorChoice::Always => true,
        ColorChoice::Never => false,
        ColorChoice::Auto => terminal && no_color.is_none_or(str::is_empty),
    }
}

/// Installs the global subscriber; RUST_LOG overrides the default `info` level.
pub fn init(format: LogFormat, color: ColorChoice) {
    let filter = EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info"));
    let no_color = std::env::var("NO_COLOR").ok();
    let ansi = use_color(color, no_color.as_deref(), std::io::stderr().is_terminal());
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr);
    let _ = match format {
        LogFormat::Text => builder.with_ansi(ansi).try_init(),
        LogFormat::Json => builder.json().with_ansi(false).try_init(),
    };
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn colour_only_on_a_terminal_without_no_color() {
        use ColorChoice::*;
        assert!(use_color(Auto, None, true));
        assert!(!use_color(Auto, None, false));
        assert!(!use_color(Auto, Some("1"), true));
        assert!(use_color(Auto, Some(""), true));
        assert!(use_color(Always, Some("1"), false));
        assert!(!use_color(Never, None, true));
    }
}
