//! Where each recorded event goes: its MCAP channel (topic) and the protobuf message
//! type (schema) it is written as. Ids are `[A-Za-z0-9_.-]`, so they are safe in
//! topic names.

use super::Event;

/// Prefix of every topic.
pub(crate) const ROOT: &str = "/locus";

/// The topic of one event: `/locus/<field>/{field,delete,world}` for field events,
/// `/locus/<field>/<robot>/{register,reset,unregister,frame}` for robot events (the
/// estimate of a frame goes to `…/<robot>/estimate`, and as a Foxglove pose to
/// `…/<robot>/pose`; a World snapshot as a Foxglove scene to `/locus/<field>/scene`).
pub(crate) fn topic(event: &Event) -> String {
    match event {
        Event::Field(r) => format!("{ROOT}/{}/field", r.field_id),
        Event::FieldDeleted(r) => format!("{ROOT}/{}/delete", r.field_id),
        Event::World(w) => format!("{ROOT}/{}/world", w.field_id),
        Event::Registered(r) => format!("{ROOT}/{}/{}/register", r.field_id, r.robot_id),
        Event::Reset(r) => format!("{ROOT}/{}/{}/reset", r.field_id, r.robot_id),
        Event::Unregistered(r) => format!("{ROOT}/{}/{}/unregister", r.field_id, r.robot_id),
        Event::Frame { frame, .. } => frame_topic(&frame.field_id, &frame.robot_id),
    }
}

pub(crate) fn frame_topic(field_id: &str, robot_id: &str) -> String {
    format!("{ROOT}/{field_id}/{robot_id}/frame")
}

pub(crate) fn estimate_topic(field_id: &str, robot_id: &str) -> String {
    format!("{ROOT}/{field_id}/{robot_id}/estimate")
}

/// The Foxglove scene of a field's World snapshots.
pub(crate) fn scene_topic(field_id: &str) -> String {
    format!("{ROOT}/{field_id}/scene")
}

/// The Foxglove pose of a robot's estimates.
pub(crate) fn pose_topic(field_id: &str, robot_id: &str) -> String {
    format!("{ROOT}/{field_id}/{robot_id}/pose")
}

/// The full protobuf name of the message an event is written as.
pub(crate) fn schema_name(event: &Event) -> &'static str {
    match event {
        Event::Field(_) => "locus.v1.CreateFieldRequest",
        Event::FieldDeleted(_) => "locus.v1.DeleteFieldRequest",
        Event::World(_) => "locus.v1.World",
        Event::Registered(_) => "locus.v1.RegisterRobotRequest",
        Event::Reset(_) => "locus.v1.ResetRobotRequest",
        Event::Unregistered(_) => "locus.v1.UnregisterRobotRequest",
        Event::Frame { .. } => "locus.v1.Frame",
    }
}

/// The schema of a frame's estimate.
pub(crate) const ESTIMATE_SCHEMA: &str = "locus.v1.Estimate";
