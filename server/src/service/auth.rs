//! The gRPC side of `crate::auth`: an interceptor that turns the `authorization`
//! metadata into a `Principal` in the request's extensions (UNAUTHENTICATED when it
//! cannot, logged through `Refusals`), and the scope check the handlers make
//! (PERMISSION_DENIED, logged by the handler like every other refusal). Both count
//! in `locus_rejected_requests_total` here, the one place each refusal is made (the
//! handlers' `to_status` never sees them).

use crate::auth::{Action, AuthError, Denied, Principal, Tokens};
use crate::refusals::Refusals;
use std::sync::Arc;
use tonic::service::Interceptor;
use tonic::{Request, Status};

/// The RPC name an authentication refusal is logged under: an interceptor sees the
/// request's metadata, not its method.
const SERVICE: &str = "Localization";

/// Authenticates every request of the service it wraps; health and reflection are
/// served without it.
#[derive(Clone)]
pub struct Authenticate {
    tokens: Arc<Tokens>,
    refusals: Arc<Refusals>,
}

impl Authenticate {
    pub fn new(tokens: Arc<Tokens>, refusals: Arc<Refusals>) -> Self {
        Self { tokens, refusals }
    }
}

impl Interceptor for Authenticate {
    fn call(&mut self, mut request: Request<()>) -> Result<Request<()>, Status> {
        let header = match request.metadata().get("authorization").map(|v| v.to_str()) {
            None => Ok(None),
            Some(Ok(v)) => Ok(Some(v)),
            Some(Err(_)) => Err(AuthError::Malformed),
        };
        match header.and_then(|h| self.tokens.authenticate_header(h)) {
            Ok(principal) => {
                request.extensions_mut().insert(principal);
                Ok(request)
            }
            Err(e) => {
                let status = Status::unauthenticated(e.to_string());
                crate::metrics::rejected("unauthenticated");
                self.refusals
                    .request_refused(SERVICE, "", "", request.remote_addr(), &status);
                Err(status)
            }
        }
    }
}

/// PERMISSION_DENIED for a principal outside its role or scope (the message names
/// the token, its role and what it may not do; the caller logs the refusal), counted
/// once as `permission_denied` (a denied frame on a stream too, whether it ends the
/// stream or is answered).
pub fn denied(e: Denied) -> Status {
    crate::metrics::rejected("permission_denied");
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
