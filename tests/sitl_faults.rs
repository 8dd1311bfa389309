//! The SITL's configured faults act on the wire as configured, and its clock keeps real time.

mod common;

use common::{Client, Sitl};
use slungload::faults::LinkFaults;
use slungload::sitl_server::config::Dropout;
use slungload::wire::dialect::*;
use std::time::Duration;

const WAIT: Duration = Duration::from_secs(30);

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn outbound_loss_and_tracker_dropout() {
    let sitl = Sitl::start(|c| {
        c.offboard.outbound = LinkFaults {
            loss: 0.5,
            ..Default::default()
        };
        c.load_tracker_dropouts = vec![Dropout {
            start_s: 1.0,
            end_s: 1.5,
        }];
    })
    .await;
    let mut c = Client::connect(sitl.offboard).await;
    c.until("2.5 s of sim time", WAIT, |h| h.time_boot_ms > 2500)
        .await;
    // ATTITUDE is sent at 100 Hz; half is lost.
    let window: Vec<_> = c
        .heard
        .attitude_times
        .iter()
        .filter(|&&t| t > 500 && t <= 2500)
        .collect();
    assert!(
        (70..=130).contains(&window.len()),
        "{} ATTITUDE of 200 arrived through 50 % loss",
        window.len()
    );
    // No load ODOMETRY stamped inside the dropout.
    let stamps: Vec<u64> = c
        .heard
        .load_odometry
        .iter()
        .map(|(_, o)| o.time_usec / 1000)
        .collect();
    assert!(
        stamps.iter().all(|&t| !(1000..1500).contains(&t)),
        "load ODOMETRY during the dropout"
    );
    assert!(stamps.iter().any(|&t| t > 1500), "and it resumes");
    let report = sitl.stop().await;
    let outbound = report
        .faults
        .iter()
        .find(|(n, _)| n == "offboard.outbound")
        .unwrap()
        .1;
    assert!(outbound.lost > 100);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn inbound_latency_delays_what_the_sitl_hears() {
    let sitl = Sitl::start(|c| {
        c.offboard.inbound = LinkFaults {
            latency_ms: 200.0,
            jitter_ms: 20.0,
            ..Default::default()
        }
    })
    .await;
    let mut c = Client::connect(sitl.offboard).await;
    c.until("first attitude", WAIT, |h| h.time_boot_ms > 100)
        .await;
    // Inbound latency: an ack comes back no sooner than 200 ms of sim time after the command.
    let sent_at = c.heard.time_boot_ms;
    let result = c
        .command(
            1,
            MavCmd::MAV_CMD_REQUEST_MESSAGE,
            [242.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        )
        .await;
    assert_eq!(result, MavResult::MAV_RESULT_ACCEPTED);
    let lag_ms = c.heard.time_boot_ms - sent_at;
    assert!(
        (190..400).contains(&lag_ms),
        "ack after {lag_ms} ms with 200 + U(0, 20) ms inbound latency"
    );
    sitl.stop().await;
}

/// At --speedup 1 the sim clock follows the wall clock, and what a loaded machine could not keep up
/// with is counted as slipped, not burst: sim time = wall time - slipped, to within the lag the
/// pacer still catches up. Two busy loops beside it make the machine slip; the account holds.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn speedup_one_follows_the_wall_clock_and_counts_what_slips() {
    let busy = common::BusyLoops::start(2);
    // The test's own clock, around the SITL's whole life: the SITL's account is checked against it
    // below, not only against itself.
    let started = std::time::Instant::now();
    let sitl = Sitl::start(|c| c.speedup = 1.0).await;
    let mut c = Client::connect(sitl.offboard).await;
    c.until("1 s of sim time", WAIT, |h| h.time_boot_ms >= 1000)
        .await;
    let report = sitl.stop().await;
    let own_wall_s = started.elapsed().as_secs_f64();
    drop(busy);
    // At speedup 1 the sim never runs ahead of the wall clock, by the test's clock; and the pacer's
    // wall time lies within the test's.
    assert!(
        report.sim_time_s <= own_wall_s + 0.002 && report.wall_time_s <= own_wall_s,
        "sim {:.4} s, the SITL's wall {:.4} s, the test's {own_wall_s:.4} s",
        report.sim_time_s,
        report.wall_time_s
    );
    let accounted = report.wall_time_s - report.slipped_wall_s;
    // The pacer's lag bound at speedup 1 (10 ms), and one physics step.
    let tolerance = 0.01 + 0.002;
    assert!(
        report.sim_time_s >= 1.0 && (accounted - report.sim_time_s).abs() <= tolerance,
        "sim {:.4} s, wall {:.4} s, slipped {:.4} s",
        report.sim_time_s,
        report.wall_time_s,
        report.slipped_wall_s
    );
}
