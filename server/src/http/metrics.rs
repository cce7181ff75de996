//! `/metrics` in the Prometheus text format: the recorded metrics (`crate::metrics`)
//! and this server's current fields and robots, read from its registry now.

use super::HttpState;
use crate::metrics::{FIELDS, ROBOTS, handle};
use axum::extract::State;
use axum::http::header;
use axum::response::IntoResponse;
use std::fmt::Write;

pub(crate) async fn metrics(State(state): State<HttpState>) -> impl IntoResponse {
    let mut text = handle().render();
    let fields = state.registry.list();
    let _ = write!(
        text,
        "# HELP {FIELDS} Fields of this server\n# TYPE {FIELDS} gauge\n{FIELDS} {}\n",
        fields.len()
    );
    let _ = writeln!(
        text,
        "# HELP {ROBOTS} Robots registered on a field\n# TYPE {ROBOTS} gauge"
    );
    for f in &fields {
        // Field ids are checked ids (letters, digits, `-`, `_`, `.`): no escaping needed.
        let _ = writeln!(text, "{ROBOTS}{{field=\"{}\"}} {}", f.id, f.robot_count());
    }
    (
        [(
            header::CONTENT_TYPE,
            "text/plain; version=0.0.4; charset=utf-8",
        )],
        text,
    )
}
