//! A value tuned in flight is state of one bridge config: it is kept beside that config, said
//! when it flies, dropped on request, and never reaches a demo or a test run in the same folder.

use slungload::wire::{self, dialect::*, MavMessage};
use std::path::Path;
use std::process::{Child, Command, Output, Stdio};
use std::time::Duration;

fn slungload_in(dir: &Path, args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_slungload"))
        .current_dir(dir)
        .args(args)
        .output()
        .expect("the binary runs")
}

/// `slungload bridge --config config/px4.toml`, started in `dir`, its autopilot link on loopback.
fn start_bridge(dir: &Path) -> (Child, std::net::SocketAddr) {
    let port = std::net::UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let child = Command::new(env!("CARGO_BIN_EXE_slungload"))
        .current_dir(dir)
        .args(["bridge", "--config", "config/px4.toml", "--link"])
        .arg(format!("udpin:127.0.0.1:{port}"))
        .env("RUST_LOG", "warn")
        .env("NO_COLOR", "1")
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    (child, format!("127.0.0.1:{port}").parse().unwrap())
}

/// Stops the bridge as Ctrl-C does, and returns what it logged.
fn stop_bridge(mut child: Child) -> String {
    let ok = Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap()
        .success();
    assert!(ok);
    assert!(child.wait().unwrap().success());
    let mut log = String::new();
    std::io::Read::read_to_string(&mut child.stderr.take().unwrap(), &mut log).unwrap();
    log
}

/// Sends `request` to the bridge every 100 ms until a frame of it passes `wanted`.
async fn until<T>(
    socket: &tokio::net::UdpSocket,
    to: std::net::SocketAddr,
    request: &[u8],
    wanted: impl Fn(&MavMessage) -> Option<T>,
) -> T {
    let mut buf = vec![0u8; 4096];
    for _ in 0..100 {
        socket.send_to(request, to).await.unwrap();
        while let Ok(Ok((n, _))) =
            tokio::time::timeout(Duration::from_millis(100), socket.recv_from(&mut buf)).await
        {
            if let Some(found) = wire::decode(&buf[..n])
                .frames
                .iter()
                .find_map(|f| wanted(&f.message))
            {
                return found;
            }
        }
    }
    panic!("the bridge never answered");
}

/// The figures line of each push in the demo's output: `p_des - p_ref off K^-1 f by X %`.
fn compliance_errors_percent(stdout: &str) -> Vec<f64> {
    stdout
        .lines()
        .filter_map(|l| l.split("off K^-1 f by ").nth(1))
        .map(|rest| rest.split(' ').next().unwrap().parse().unwrap())
        .collect()
}

/// The steps that once changed every later demo and test: a bridge run in a folder, SL_ADM_K set
/// to 5 from the ground station, then a demo in the same folder. The value is kept beside the
/// config, not in the working folder; the demo flies its own config (3 %, not 20 %); the bridge,
/// started again, says in its log and in one STATUSTEXT that the saved value flies; `check` shows
/// it; `slungload tuning --drop` takes it away.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_value_tuned_in_flight_stays_with_its_config_and_is_said_when_it_flies() {
    let work = tempfile::tempdir().unwrap();
    let dir = work.path();
    std::fs::create_dir(dir.join("config")).unwrap();
    let manifest = Path::new(env!("CARGO_MANIFEST_DIR"));
    std::fs::copy(
        manifest.join("config/px4.toml"),
        dir.join("config/px4.toml"),
    )
    .unwrap();
    let socket = tokio::net::UdpSocket::bind("127.0.0.1:0").await.unwrap();
    let gcs = wire::header(255, 190, 0);

    // 1-2. The bridge, and SL_ADM_K = 5 from the ground station (PARAM_SET to component 191).
    let (bridge, to) = start_bridge(dir);
    let set = wire::encode(
        &gcs,
        &MavMessage::PARAM_SET(PARAM_SET_DATA {
            param_value: 5.0,
            target_system: 1,
            target_component: 191,
            param_id: "SL_ADM_K".into(),
            param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
        }),
    );
    let taken = until(&socket, to, &set, |m| match m {
        MavMessage::PARAM_VALUE(p) if wire::text(&p.param_id) == "SL_ADM_K" => {
            (p.param_value == 5.0).then_some(p.param_value)
        }
        _ => None,
    })
    .await;
    assert_eq!(taken, 5.0);
    stop_bridge(bridge);
    let kept = dir.join("config/px4.tuning.toml");
    let saved = std::fs::read_to_string(&kept).expect("kept beside the config");
    assert!(saved.contains("SL_ADM_K = 5"), "{saved}");
    assert!(
        !dir.join("out/bridge/tuning.toml").exists(),
        "nothing kept in the working folder"
    );

    // 3. A demo in the same folder, over the output of an earlier demo that was tuned too.
    std::fs::create_dir_all(dir.join("out/demo/bridge")).unwrap();
    std::fs::write(dir.join("out/demo/bridge/tuning.toml"), "SL_ADM_K = 5.0\n").unwrap();
    let demo = slungload_in(dir, &["demo", "--speedup", "10"]);
    let stdout = String::from_utf8_lossy(&demo.stdout);
    assert!(
        demo.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&demo.stderr)
    );
    let errors = compliance_errors_percent(&stdout);
    assert_eq!(errors.len(), 2, "{stdout}");
    assert!(
        errors.iter().all(|&e| e < 10.0),
        "the demo flew a tuned stiffness: {errors:?}\n{stdout}"
    );
    assert!(!String::from_utf8_lossy(&demo.stderr).contains("tuned value applied"));

    // 4. Started again, the bridge says that the saved value flies: in its log, beside the
    // config's value, and once to the first autopilot it hears.
    let (bridge, to) = start_bridge(dir);
    let heartbeat = wire::encode(
        &wire::header(1, 1, 0),
        &slungload::loadgen::px4_offboard_heartbeat(),
    );
    let said = until(&socket, to, &heartbeat, |m| match m {
        MavMessage::STATUSTEXT(s) if wire::text(&s.text).contains("tuned") => {
            Some((wire::text(&s.text), s.severity))
        }
        _ => None,
    })
    .await;
    assert_eq!(
        said,
        (
            "SL: 1 tuned value applied".to_string(),
            MavSeverity::MAV_SEVERITY_NOTICE
        )
    );
    let log = stop_bridge(bridge);
    assert!(
        log.contains("tuned value applied: SL_ADM_K = 5 (config: 4)"),
        "{log}"
    );
    let check = slungload_in(dir, &["check", "config/px4.toml"]);
    let shown = String::from_utf8_lossy(&check.stdout);
    assert!(shown.contains("SL_ADM_K = 5 (config: 4)"), "{shown}");

    // 5. Dropped: the config flies as written.
    let dropped = slungload_in(dir, &["tuning", "config/px4.toml", "--drop"]);
    assert!(dropped.status.success());
    assert!(!kept.exists());
    let check = slungload_in(dir, &["check", "config/px4.toml"]);
    let shown = String::from_utf8_lossy(&check.stdout);
    assert!(!shown.contains("tuned value"), "{shown}");
}
