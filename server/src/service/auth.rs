//! The gRPC side of `crate::auth`: an interceptor that turns the `authorization`
//! metadata into a `Principal` in the request's extensions (UNAUTHENTICATED when it
//! cannot), and the scope check the handlers make (PERMISSION_DENIED).

use crate::auth::{Action, AuthError, Denied, Principal, Tokens};
use std::sync::Arc;
use tonic::service::Interceptor;
use tonic::{Request, Status};
use tracing::debug;

/// Authenticates every request of the service it wraps; health and reflection are
/// served without it.
#[derive(Debug, Clone)]
pub struct Authenticate {
    tokens: Arc<Tokens>,
}

impl Authenticate {
    pub fn new(tokens: Arc<Tokens>) -> Self {
        Self { tokens }
    }
}

impl Interceptor for Authenticate {
    fn call(&mut self, mut request: Request<()>) -> Result<Request<()>, Status> {
        let header = match request.metadata().get("authorization").map(|v| v.to_str()) {
            None => None,
            Some(Ok(v)) => Some(v),
            Some(Err(_)) => return Err(unauthenticated(AuthError::Malformed)),
        };
        let principal = self
            .tokens
            .authenticate_header(header)
            .map_err(unauthenticated)?;
        request.extensions_mut().insert(principal);
        Ok(request)
    }
}

fn unauthenticated(e: AuthError) -> Status {
    debug!(error = %e, "request refused: not authenticated");
    Status::unauthenticated(e.to_string())
}

/// PERMISSION_DENIED for a principal outside its role or scope.
pub fn denied(e: Denied) -> Status {
    debug!(token = %e.name, role = ?e.role, what = %e.what, "request refused: permission denied");
    Status::permission_denied(e.to_string())
}

/// The caller the interceptor put on this request.
pub fn principal<T>(request: &Request<T>) -> Result<Principal, Status> {
    request
        .extensions()
        .get::<Principal>()
        .cloned()
        .ok_or_else(|| Status::internal("request reached the service without authentication"))
}

/// The caller, if it may take `action` on `field` (and `robot`).
pub fn authorize<T>(
    request: &Request<T>,
    action: Action,
    field: &str,
    robot: Option<&str>,
) -> Result<Principal, Status> {
    let p = principal(request)?;
    p.may(action, field, robot).map_err(denied)?;
    Ok(p)
}
