//! The live monitor: a static page (`server/assets/monitor/`, embedded at build time,
//! no build step) that lists the fields, draws the chosen field's map and follows its
//! world feed; and the field list it starts from (`/api/fields`, as ListFields).

use super::HttpState;
use crate::service::fields_message;
use axum::Json;
use axum::extract::State;
use axum::http::header;
use axum::response::{Html, IntoResponse};
use locus_proto::v1 as pb;

const INDEX_HTML: &str = include_str!("../../assets/monitor/index.html");
const MONITOR_JS: &str = include_str!("../../assets/monitor/monitor.js");
const MONITOR_CSS: &str = include_str!("../../assets/monitor/monitor.css");

pub(crate) async fn index() -> Html<&'static str> {
    Html(INDEX_HTML)
}

pub(crate) async fn script() -> impl IntoResponse {
    (
        [(header::CONTENT_TYPE, "text/javascript; charset=utf-8")],
        MONITOR_JS,
    )
}

pub(crate) async fn style() -> impl IntoResponse {
    (
        [(header::CONTENT_TYPE, "text/css; charset=utf-8")],
        MONITOR_CSS,
    )
}

/// Every field with its map, as ListFields answers.
pub(crate) async fn fields(State(state): State<HttpState>) -> Json<pb::ListFieldsResponse> {
    Json(fields_message(&state.registry))
}
