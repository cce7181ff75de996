//! Aligned text tables for the terminal, and the one spelling of enum values.

/// How a column is aligned.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Align {
    Left,
    Right,
}

/// Prints `header` and `rows` as columns separated by two spaces, each as wide as its
/// widest cell; trailing spaces trimmed.
pub fn print(header: &[&str], align: &[Align], rows: &[Vec<String>]) {
    for line in render(header, align, rows) {
        println!("{line}");
    }
}

/// The lines `print` writes.
pub fn render(header: &[&str], align: &[Align], rows: &[Vec<String>]) -> Vec<String> {
    let header: Vec<String> = header.iter().map(|h| h.to_string()).collect();
    let mut width = vec![0usize; header.len()];
    for row in std::iter::once(&header).chain(rows) {
        for (w, c) in width.iter_mut().zip(row) {
            *w = (*w).max(c.chars().count());
        }
    }
    std::iter::once(&header)
        .chain(rows)
        .map(|row| {
            let mut line = String::new();
            for (i, c) in row.iter().enumerate() {
                let pad = " ".repeat(width[i].saturating_sub(c.chars().count()));
                match align.get(i).copied().unwrap_or(Align::Left) {
                    Align::Left => line.push_str(&format!("{c}{pad}  ")),
                    Align::Right => line.push_str(&format!("{pad}{c}  ")),
                }
            }
            line.trim_end().to_string()
        })
        .collect()
}

/// A proto enum value as the config file and the command line spell it:
/// `COLOR_SKY_BLUE` → `sky-blue`, `LOCALIZER_KIND_BORDER_KALMAN` → `border-kalman`.
pub fn spelling(proto_name: &str, prefix: &str) -> String {
    proto_name
        .strip_prefix(prefix)
        .unwrap_or(proto_name)
        .to_ascii_lowercase()
        .replace('_', "-")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn columns_are_aligned() {
        let rows = vec![
            vec!["a".to_string(), "1.5".to_string()],
            vec!["long-name".to_string(), "12.25".to_string()],
        ];
        let lines = render(&["ID", "X"], &[Align::Left, Align::Right], &rows);
        assert_eq!(
            lines,
            ["ID             X", "a            1.5", "long-name  12.25"]
        );
        assert_eq!(spelling("COLOR_SKY_BLUE", "COLOR_"), "sky-blue");
    }
}
