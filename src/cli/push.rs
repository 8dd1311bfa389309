//! `slungload push`: pushes the load of a running SITL, as a person would. Sends MAV_CMD_USER_1
//! (force N, E, D in newtons, duration in seconds) to its load tracker component, resends until
//! acknowledged, and fails if the push is refused or nothing answers.

use anyhow::Result;
use std::time::Instant;

#[derive(clap::Args)]
pub struct PushArgs {
    /// Force on the load, NED, N: north,east,down (e.g. 2,0,0).
    #[arg(
        long,
        value_delimiter = ',',
        allow_negative_numbers = true,
        required = true
    )]
    force: Vec<f32>,
    /// How long the push lasts, s.
    #[arg(long, default_value_t = 3.0)]
    duration: f32,
    /// The SITL's address (its offboard link).
    #[arg(long, default_value = "127.0.0.1:14580")]
    to: std::net::SocketAddr,
    /// Target system.
    #[arg(long, default_value_t = 1)]
    system: u8,
    /// Target component (the load tracker).
    #[arg(long, default_value_t = 25)]
    component: u8,
}

pub fn run(args: PushArgs) -> Result<()> {
    use slungload::wire::{self, dialect::*, MavMessage};
    if args.force.len() != 3 || !args.force.iter().all(|f| f.is_finite()) {
        anyhow::bail!(
            "--force takes three numbers, north,east,down in newtons (e.g. --force 2,0,0)"
        );
    }
    let socket = std::net::UdpSocket::bind("0.0.0.0:0")?;
    socket.set_read_timeout(Some(std::time::Duration::from_millis(500)))?;
    let command = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        param1: args.force[0],
        param2: args.force[1],
        param3: args.force[2],
        param4: args.duration,
        command: slungload::sitl_server::server::PUSH_COMMAND,
        target_system: args.system,
        target_component: args.component,
        ..Default::default()
    });
    let mut buf = [0u8; 2048];
    // The command protocol: resend until acknowledged, a few times.
    for attempt in 0..5u8 {
        socket.send_to(
            &wire::encode(&wire::header(255, 190, attempt), &command),
            args.to,
        )?;
        let deadline = Instant::now() + std::time::Duration::from_millis(500);
        while Instant::now() < deadline {
            let Ok((n, _)) = socket.recv_from(&mut buf) else {
                break;
            };
            for frame in wire::decode(&buf[..n]).frames {
                if let MavMessage::COMMAND_ACK(ack) = frame.message {
                    if ack.command == slungload::sitl_server::server::PUSH_COMMAND {
                        println!(
                            "push {:?} N for {} s: {:?}",
                            args.force, args.duration, ack.result
                        );
                        return if ack.result == MavResult::MAV_RESULT_ACCEPTED {
                            Ok(())
                        } else {
                            Err(anyhow::anyhow!("push refused: {:?}", ack.result))
                        };
                    }
                }
            }
        }
    }
    Err(anyhow::anyhow!(
        "no answer from {} (is `slungload sitl` running?)",
        args.to
    ))
}
