//! Proves that a control tick allocates nothing on the heap, across every phase, with vision,
//! transitions and the safety layers active. Its own test binary: the counting allocator is
//! process-wide, and this file holds a single test so no other test allocates concurrently.

use std::alloc::System;

use control::BIAS_SAMPLES;
use control::{ControlConfig, EstimateSource, InsertionController, Phase, TickInput};
use nalgebra::Translation3;
use rand::SeedableRng;
use sim::{ContactSim, NoisyEstimates, SimTask, TaskErrors};
use stats_alloc::{INSTRUMENTED_SYSTEM, Region, StatsAlloc};

#[global_allocator]
static GLOBAL: &StatsAlloc<System> = &INSTRUMENTED_SYSTEM;

#[test]
fn control_tick_never_allocates() {
    let config = ControlConfig::default();
    let task = SimTask::classic_pih();
    let mut phases_seen = Vec::new();
    let mut ticks = 0_u64;
    let mut heap_events = 0_usize;
    for (seed, vision) in [(3_u64, true), (4, false), (5, true)] {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let errors = TaskErrors::sample(&task, &mut rng);
        let hole = SimTask::world_from_presumed_hole();
        let start = hole * Translation3::new(0.0, 0.0, -task.start_height_m);
        let mut sim = ContactSim::new(&task, &config, &hole, &errors, &start, seed);
        let mut camera = NoisyEstimates::new(task.estimates, seed);
        let mut controller = InsertionController::new(&config).unwrap();
        let bias = sim.mean_reading(BIAS_SAMPLES);
        controller.zero_sensor_bias(&bias, &start).unwrap();
        controller.start(0.0, &start, &hole).unwrap();
        for k in 1..=10_000 {
            let t = f64::from(k) * config.timing.period_s;
            let wrench = sim.measure();
            camera.observe(t, &sim.true_offset_m());
            let input = TickInput {
                stamp_s: t,
                wrench_sensor: wrench,
                world_from_tip: *sim.world_from_tip(),
                estimate: if vision { camera.latest(t) } else { None },
            };
            let region = Region::new(GLOBAL);
            let out = controller.tick(&input);
            let change = region.change();
            heap_events += change.allocations + change.reallocations;
            ticks += 1;
            sim.command(&out.command);
            if phases_seen.last() != Some(&out.phase) {
                phases_seen.push(out.phase);
            }
            if out.phase.is_terminal() {
                // Keep ticking through the hold: the terminal path must not allocate either.
                if k % 500 == 0 {
                    break;
                }
            }
        }
    }
    for phase in [Phase::Approach, Phase::Search, Phase::Insert, Phase::Done] {
        assert!(
            phases_seen.contains(&phase),
            "{phase:?} not exercised: {phases_seen:?}"
        );
    }
    assert!(ticks > 3000);
    assert_eq!(
        heap_events, 0,
        "{heap_events} heap allocations in {ticks} ticks"
    );
}
