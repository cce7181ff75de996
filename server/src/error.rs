//! Errors of the domain core; the service layer maps each variant to one gRPC code.

use crate::frame::validation::FrameError;
use locus_field::ids::IdError;
use locus_field::map::MapError;
use thiserror::Error;

#[derive(Debug, Clone, PartialEq, Error)]
pub enum LocusError {
    /// A request field holds a bad value; `field` names it.
    #[error("{field}: {reason}")]
    InvalidArgument { field: String, reason: String },
    #[error("{0}")]
    NotFound(String),
    #[error("{0}")]
    AlreadyExists(String),
    #[error("{0}")]
    ResourceExhausted(String),
    /// Too busy for now (a full frame queue, every frame-stream slot taken): unlike a
    /// limit that waiting does not lift, the client is told to retry after a pushback.
    #[error("{0}")]
    Overloaded(String),
    /// The request is well-formed but the field cannot serve it (e.g. a border-line
    /// localizer on a field without walls).
    #[error("{0}")]
    FailedPrecondition(String),
    #[error(transparent)]
    Frame(#[from] FrameError),
}

impl LocusError {
    pub fn invalid(field: impl Into<String>, reason: impl Into<String>) -> Self {
        LocusError::InvalidArgument {
            field: field.into(),
            reason: reason.into(),
        }
    }

    /// The `reason` label of a refused request in `locus_rejected_requests_total`.
    pub fn reason(&self) -> &'static str {
        match self {
            LocusError::InvalidArgument { .. } => "invalid_argument",
            LocusError::Frame(_) => "invalid_frame",
            LocusError::NotFound(_) => "not_found",
            LocusError::AlreadyExists(_) => "already_exists",
            LocusError::ResourceExhausted(_) | LocusError::Overloaded(_) => "resource_exhausted",
            LocusError::FailedPrecondition(_) => "failed_precondition",
        }
    }
}

impl From<MapError> for LocusError {
    fn from(e: MapError) -> Self {
        LocusError::invalid(e.field, e.reason)
    }
}

impl From<IdError> for LocusError {
    fn from(e: IdError) -> Self {
        LocusError::invalid(e.field, e.reason)
    }
}
