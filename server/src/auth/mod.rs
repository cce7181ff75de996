//! Who may do what: bearer tokens (stored as SHA-256 hashes), their roles and scopes.
//! No gRPC or HTTP types live here, so the gRPC interceptor (`service::auth`) and an
//! HTTP layer share one answer: `Tokens::authenticate_header` gives the caller's
//! `Principal`, and `Principal::may` says whether it may take an `Action` on a field
//! (and robot).

pub mod roles;
pub mod tokens;

pub use roles::{Action, Denied, Principal, Role};
pub use tokens::{AuthConfig, AuthError, TokenEntry, Tokens, hash_token};
