//! The HTTP side behind the gRPC side's tokens: `authorization: Bearer …`, or, for the
//! browser's EventSource that cannot set headers, `?token=…` (the monitor page passes
//! on the token of its own URL). A field's world and feed need read access to that
//! field; the page, the field list and `/metrics` cover every field, so they need a
//! role that reads every field (observer or admin).

use super::HttpAuth;
use crate::auth::{Action, Role, Tokens};
use axum::http::StatusCode;
use axum::http::header::AUTHORIZATION;
use axum::http::request::Parts;
use std::sync::Arc;

/// The hook for `HttpState::auth`; `None` (every request allowed) without tokens.
pub(crate) fn token_auth(tokens: Arc<Tokens>) -> Option<HttpAuth> {
    if tokens.is_open() {
        return None;
    }
    Some(Arc::new(move |parts: &Parts| check(&tokens, parts)))
}

fn check(tokens: &Tokens, parts: &Parts) -> Result<(), StatusCode> {
    let header = parts
        .headers
        .get(AUTHORIZATION)
        .and_then(|v| v.to_str().ok())
        .map(str::to_string);
    let query = parts
        .uri
        .query()
        .and_then(|q| q.split('&').find_map(|kv| kv.strip_prefix("token=")))
        .map(|t| format!("Bearer {t}"));
    let principal = tokens
        .authenticate_header(header.or(query).as_deref())
        .map_err(|_| StatusCode::UNAUTHORIZED)?;
    let field = parts
        .uri
        .path()
        .strip_prefix("/api/fields/")
        .and_then(|rest| rest.split('/').next());
    let allowed = match field {
        Some(field) => principal.may(Action::Read, field, None).is_ok(),
        None => principal.role != Role::Robot,
    };
    if allowed {
        Ok(())
    } else {
        Err(StatusCode::FORBIDDEN)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::auth::{AuthConfig, TokenEntry, hash_token};
    use axum::http::Request;

    fn tokens() -> Arc<Tokens> {
        let entry = |name: &str, role: Role, field: Option<&str>| TokenEntry {
            name: name.into(),
            role,
            sha256: hash_token(name),
            field: field.map(str::to_string),
            robots: Vec::new(),
        };
        Arc::new(Tokens::new(&AuthConfig {
            allow_unauthenticated: false,
            tokens: vec![
                entry("watch", Role::Observer, None),
                entry("bot", Role::Robot, Some("home")),
            ],
        }))
    }

    fn code(auth: &HttpAuth, uri: &str, bearer: Option<&str>) -> Result<(), StatusCode> {
        let mut request = Request::get(uri);
        if let Some(b) = bearer {
            request = request.header(AUTHORIZATION, format!("Bearer {b}"));
        }
        let (parts, ()) = request.body(()).unwrap().into_parts();
        auth(&parts)
    }

    #[test]
    fn observers_read_everything_robots_their_field_and_strangers_nothing() {
        assert!(token_auth(Arc::new(Tokens::new(&AuthConfig::default()))).is_none());
        let auth = token_auth(tokens()).unwrap();
        assert_eq!(code(&auth, "/metrics", None), Err(StatusCode::UNAUTHORIZED));
        assert_eq!(
            code(&auth, "/metrics", Some("nope")),
            Err(StatusCode::UNAUTHORIZED)
        );
        assert_eq!(code(&auth, "/metrics", Some("watch")), Ok(()));
        assert_eq!(
            code(&auth, "/api/fields/away/feed?token=watch", None),
            Ok(())
        );
        assert_eq!(code(&auth, "/api/fields/home/world", Some("bot")), Ok(()));
        assert_eq!(
            code(&auth, "/api/fields/away/world", Some("bot")),
            Err(StatusCode::FORBIDDEN)
        );
        assert_eq!(
            code(&auth, "/metrics", Some("bot")),
            Err(StatusCode::FORBIDDEN)
        );
    }
}
