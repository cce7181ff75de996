//! `locus replay`: a recording pushed to a server again, and its estimates compared
//! with the recorded ones.

use super::table::{Align, print};
use locus_client::LocusClient;
use locus_client::replay::compare::Spread;
use locus_client::replay::recording::Recording;
use locus_client::replay::{Pace, ReplayReport, replay};
use std::path::PathBuf;

fn spread(s: Option<Spread>, digits: usize) -> [String; 2] {
    s.map_or(["-".into(), "-".into()], |s| {
        [
            format!("{:.digits$}", s.median),
            format!("{:.digits$}", s.max),
        ]
    })
}

pub async fn run(
    client: &mut LocusClient,
    files: &[PathBuf],
    pace: Pace,
    compare: bool,
    json: bool,
) -> anyhow::Result<()> {
    let rec = Recording::read(files)?;
    let report = replay(client, &rec, pace).await?;
    if json {
        println!("{}", serde_json::to_string(&report)?);
        return Ok(());
    }
    print_report(&rec, &report, compare);
    Ok(())
}

fn print_report(rec: &Recording, r: &ReplayReport, compare: bool) {
    for (recorded, id) in &r.fields {
        println!("field {recorded} replayed as {id}");
    }
    println!(
        "{} robots, {} frames in {:.2} s ({} refused{})",
        r.robots,
        r.frames,
        r.elapsed_s,
        r.refused,
        r.first_refusal
            .as_ref()
            .map_or(String::new(), |f| format!(", first: {f}"))
    );
    if let Some(seed) = rec.seed() {
        println!("recorded with server seed {seed}");
    }
    if !compare {
        return;
    }
    println!(
        "{} of {} estimates identical to the recorded ones",
        r.identical, r.compared
    );
    let rows: Vec<Vec<String>> = r
        .per_robot
        .iter()
        .map(|d| {
            let [pm, px] = spread(d.position_m, 4);
            let [hm, hx] = spread(d.heading_rad, 4);
            vec![
                d.field_id.clone(),
                d.robot_id.clone(),
                d.estimates.to_string(),
                d.identical.to_string(),
                pm,
                px,
                hm,
                hx,
            ]
        })
        .chain(r.ball.iter().map(|b| {
            let [m, x] = spread(b.position_m, 4);
            vec![
                b.field_id.clone(),
                "ball".into(),
                b.estimates.to_string(),
                "-".into(),
                m,
                x,
                "-".into(),
                "-".into(),
            ]
        }))
        .collect();
    for b in r.ball.iter().filter(|b| b.availability_differs > 0) {
        println!(
            "field {}: {} estimates had a ball on one side only",
            b.field_id, b.availability_differs
        );
    }
    let (l, rr) = (Align::Left, Align::Right);
    print(
        &[
            "field",
            "robot",
            "estimates",
            "identical",
            "pos median m",
            "pos max m",
            "θ median rad",
            "θ max rad",
        ],
        &[l, l, rr, rr, rr, rr, rr, rr],
        &rows,
    );
}
