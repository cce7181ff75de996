//! Roles and scopes: what a `Principal` may do.

use serde::{Deserialize, Serialize};
use thiserror::Error;

/// What a token is for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Role {
    /// Everything: create and delete fields, drive any robot, read everything.
    Admin,
    /// One field (and optionally a list of robot ids): register, push or stream
    /// frames, reset and unregister its robots, and read that field.
    Robot,
    /// Reads only: GetField, ListFields, GetWorld, WatchWorld on every field.
    Observer,
}

/// The kinds of request, as far as permissions go.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Action {
    /// CreateField, DeleteField.
    ManageFields,
    /// GetField, GetWorld, WatchWorld (and ListFields, field by field).
    Read,
    /// RegisterRobot, PushFrame, StreamFrames, ResetRobot, UnregisterRobot.
    DriveRobot,
}

/// The caller of a request, once authenticated.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Principal {
    /// The token's name from the config (`open` when no tokens are configured).
    pub name: String,
    pub role: Role,
    /// Robot role: the one field it may touch.
    pub field: Option<String>,
    /// Robot role: the robot ids it may drive; empty means any robot of its field.
    pub robots: Vec<String>,
}

/// Why a principal may not do something (PERMISSION_DENIED).
#[derive(Debug, Clone, PartialEq, Eq, Error)]
#[error("token '{name}' ({role:?}) may not {what}")]
pub struct Denied {
    pub name: String,
    pub role: Role,
    pub what: String,
}

impl Principal {
    /// The caller of a server with no tokens configured: may do everything.
    pub fn open() -> Self {
        Self {
            name: "open".into(),
            role: Role::Admin,
            field: None,
            robots: Vec::new(),
        }
    }

    /// Whether this principal may take `action` on `field` (and, for DriveRobot,
    /// `robot`). Ids are compared as given, before any lookup, so an out-of-scope
    /// caller learns nothing about which fields or robots exist.
    pub fn may(&self, action: Action, field: &str, robot: Option<&str>) -> Result<(), Denied> {
        let allowed = match (self.role, action) {
            (Role::Admin, _) => true,
            (Role::Observer, Action::Read) => true,
            (Role::Observer, _) => false,
            (Role::Robot, Action::ManageFields) => false,
            (Role::Robot, Action::Read) => self.owns_field(field),
            (Role::Robot, Action::DriveRobot) => {
                self.owns_field(field)
                    && (self.robots.is_empty()
                        || robot.is_some_and(|r| self.robots.iter().any(|own| own == r)))
            }
        };
        if allowed {
            return Ok(());
        }
        let what = match (action, robot) {
            (Action::ManageFields, _) => format!("create or delete field '{field}'"),
            (Action::Read, _) => format!("read field '{field}'"),
            (Action::DriveRobot, Some(r)) => format!("drive robot '{r}' on field '{field}'"),
            (Action::DriveRobot, None) => format!("drive robots on field '{field}'"),
        };
        Err(Denied {
            name: self.name.clone(),
            role: self.role,
            what: shorten(&what),
        })
    }

    fn owns_field(&self, field: &str) -> bool {
        self.field.as_deref() == Some(field)
    }
}

/// Client-chosen ids end up in the message: keep it short.
fn shorten(s: &str) -> String {
    const MAX: usize = 160;
    if s.len() <= MAX {
        return s.to_string();
    }
    let mut end = MAX;
    while !s.is_char_boundary(end) {
        end -= 1;
    }
    format!("{}…", &s[..end])
}

#[cfg(test)]
mod tests {
    use super::*;

    fn robot(robots: &[&str]) -> Principal {
        Principal {
            name: "r".into(),
            role: Role::Robot,
            field: Some("home".into()),
            robots: robots.iter().map(|s| s.to_string()).collect(),
        }
    }

    #[test]
    fn admin_may_everything_observer_only_reads() {
        let admin = Principal::open();
        for a in [Action::ManageFields, Action::Read, Action::DriveRobot] {
            assert!(admin.may(a, "any", Some("x")).is_ok());
        }
        let observer = Principal {
            role: Role::Observer,
            ..Principal::open()
        };
        assert!(observer.may(Action::Read, "any", None).is_ok());
        assert!(observer.may(Action::DriveRobot, "any", Some("x")).is_err());
        assert!(observer.may(Action::ManageFields, "any", None).is_err());
    }

    #[test]
    fn robot_is_scoped_to_its_field_and_robots() {
        let any = robot(&[]);
        assert!(any.may(Action::DriveRobot, "home", Some("r9")).is_ok());
        assert!(any.may(Action::DriveRobot, "away", Some("r9")).is_err());
        assert!(any.may(Action::Read, "home", None).is_ok());
        assert!(any.may(Action::Read, "away", None).is_err());
        assert!(any.may(Action::ManageFields, "home", None).is_err());
        let listed = robot(&["r1", "r2"]);
        assert!(listed.may(Action::DriveRobot, "home", Some("r2")).is_ok());
        let e = listed
            .may(Action::DriveRobot, "home", Some("r3"))
            .unwrap_err();
        assert_eq!(
            e.to_string(),
            "token 'r' (Robot) may not drive robot 'r3' on field 'home'"
        );
        let long = "x".repeat(10_000);
        assert!(
            any.may(Action::Read, &long, None)
                .unwrap_err()
                .to_string()
                .len()
                < 300
        );
    }
}
