#![allow(clippy::unwrap_used, clippy::expect_used)]
//! An outside peer reads the simulated cell: SDU's ur-rtde Python package (installed by
//! `scripts/setup`) connects to RTDE on 127.0.0.1:30004 with its default recipe and reads
//! `getActualTCPPose()` and `getActualTCPForce()`.

use std::process::Command;

use control::ur::pose_to_vector;
use nalgebra::Translation3;
use sim::{CellOptions, CellServer, SimTask, TrialCase};

const PEER: &str = r#"
import json, rtde_receive
r = rtde_receive.RTDEReceiveInterface("127.0.0.1")
pose, force = r.getActualTCPPose(), r.getActualTCPForce()
print(json.dumps({"pose": pose, "force": force, "connected": r.isConnected()}))
r.disconnect()
"#;

#[test]
fn ur_rtde_reads_the_pose_and_force_of_the_simulated_cell() {
    let case = TrialCase::named("8/10").unwrap();
    let start = SimTask::world_from_presumed_hole()
        * Translation3::new(0.0, 0.0, -case.task.start_height_m);
    let _cell = CellServer::start(CellOptions::standard("127.0.0.1", case)).unwrap();
    let out = Command::new("python3")
        .arg("-c")
        .arg(PEER)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "ur-rtde failed (is it installed? scripts/setup does): {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    let line = stdout.lines().find(|l| l.starts_with('{')).unwrap();
    let json: serde_json::Value = serde_json::from_str(line).unwrap();
    assert_eq!(json["connected"], true);
    let pose: Vec<f64> = serde_json::from_value(json["pose"].clone()).unwrap();
    // Regression: `zip` over an empty pose compared nothing and passed.
    assert_eq!(pose.len(), 6, "{pose:?}");
    let want = pose_to_vector(&start);
    for (got, want) in pose.iter().zip(want) {
        assert!((got - want).abs() < 1e-6, "{pose:?} vs {want:?}");
    }
    let force: Vec<f64> = serde_json::from_value(json["force"].clone()).unwrap();
    assert_eq!(force.len(), 6);
    // In free air the sensor reads its bias, the payload and noise: a few newtons at most.
    assert!(
        force.iter().all(|f| f.is_finite() && f.abs() < 20.0),
        "{force:?}"
    );
}
