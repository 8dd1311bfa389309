//! The bridge's stream requests (MAV_CMD_SET_MESSAGE_INTERVAL), sent one at a time until each is
//! answered.
//!
//! A request lost on the link leaves a stream at the autopilot's default rate (PX4's ODOMETRY:
//! 30 Hz) until it is asked again, and the bridge makes a relative load sample absolute with the
//! vehicle's state at its instant: over 33-100 ms gaps of vehicle state, `w x r` put the load's
//! velocity metres per second off in a manoeuvre (docs/robustness.md). So each request is sent
//! again until a COMMAND_ACK answers it. A COMMAND_ACK does not say which message's interval it
//! answers, so the next request goes only once the current one is answered, as MAVSDK does with
//! commands of one id; the answer then names its message. No clock and no IO: the engine hands in
//! its wall time and sends what it is given.

use crate::wire::dialect::MavResult;
use std::collections::VecDeque;

/// How long a request waits for its COMMAND_ACK before it is sent again, wall s.
pub const ACK_TIMEOUT_S: f64 = 0.25;
/// How many times a request is sent before the next one goes, unanswered.
pub const TRIES: u32 = 5;

/// One SET_MESSAGE_INTERVAL: `message_id` every `interval_us` µs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Request {
    pub message_id: u32,
    pub interval_us: f32,
}

/// What the operator should hear about a request, once per message and kind.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Trouble {
    /// The autopilot answered with this result: asking again would not help.
    Refused { message_id: u32, result: MavResult },
    /// No answer to any of the [`TRIES`]; the stream may run at the autopilot's default rate.
    Unanswered { message_id: u32 },
}

/// The round of requests in flight: the current one first.
#[derive(Debug, Default)]
pub struct StreamRequests {
    queue: VecDeque<Request>,
    sent_wall_s: f64,
    tries: u32,
    told: Vec<Trouble>,
}

impl StreamRequests {
    /// A new round (what was left of the last one is dropped: this one asks for it all again).
    /// Returns the request to send now.
    pub fn start(
        &mut self,
        requests: impl IntoIterator<Item = Request>,
        wall_s: f64,
    ) -> Option<Request> {
        self.queue = requests.into_iter().collect();
        self.tries = 0;
        self.send_current(wall_s)
    }

    /// The autopilot answered the current request with `result`. Returns what to tell (the first
    /// refusal of a message) and the request to send next.
    pub fn answered(
        &mut self,
        result: MavResult,
        wall_s: f64,
    ) -> (Option<Trouble>, Option<Request>) {
        let Some(current) = self.queue.pop_front() else {
            return (None, None); // a late answer to a request already given up on
        };
        let trouble = (result != MavResult::MAV_RESULT_ACCEPTED)
            .then_some(Trouble::Refused {
                message_id: current.message_id,
                result,
            })
            .and_then(|t| self.first_time(t));
        self.tries = 0;
        (trouble, self.send_current(wall_s))
    }

    /// At `wall_s`: the current request again once its answer is overdue, or the next one after
    /// the last try. Returns what to tell and the request to send.
    pub fn poll(&mut self, wall_s: f64) -> (Option<Trouble>, Option<Request>) {
        let Some(&current) = self.queue.front() else {
            return (None, None);
        };
        if wall_s - self.sent_wall_s < ACK_TIMEOUT_S {
            return (None, None);
        }
        if self.tries < TRIES {
            return (None, self.send_current(wall_s));
        }
        self.queue.pop_front();
        self.tries = 0;
        let trouble = self.first_time(Trouble::Unanswered {
            message_id: current.message_id,
        });
        (trouble, self.send_current(wall_s))
    }

    /// Requests not yet answered, the current one included.
    pub fn pending(&self) -> usize {
        self.queue.len()
    }

    fn send_current(&mut self, wall_s: f64) -> Option<Request> {
        let current = *self.queue.front()?;
        self.sent_wall_s = wall_s;
        self.tries += 1;
        Some(current)
    }

    fn first_time(&mut self, trouble: Trouble) -> Option<Trouble> {
        if self.told.contains(&trouble) {
            return None;
        }
        self.told.push(trouble);
        Some(trouble)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const ODOMETRY: Request = Request {
        message_id: 331,
        interval_us: 10_000.0,
    };
    const HEARTBEAT: Request = Request {
        message_id: 0,
        interval_us: 10_000.0,
    };

    #[test]
    fn one_at_a_time_each_answer_sends_the_next() {
        let mut r = StreamRequests::default();
        assert_eq!(r.start([ODOMETRY, HEARTBEAT], 0.0), Some(ODOMETRY));
        // Not overdue yet: nothing.
        assert_eq!(r.poll(0.1), (None, None));
        assert_eq!(
            r.answered(MavResult::MAV_RESULT_ACCEPTED, 0.1),
            (None, Some(HEARTBEAT))
        );
        assert_eq!(
            r.answered(MavResult::MAV_RESULT_ACCEPTED, 0.2),
            (None, None)
        );
        assert_eq!(r.pending(), 0);
        // A late answer changes nothing.
        assert_eq!(
            r.answered(MavResult::MAV_RESULT_ACCEPTED, 0.3),
            (None, None)
        );
        assert_eq!(r.poll(5.0), (None, None));
    }

    #[test]
    fn an_unanswered_request_is_sent_again_then_given_up_and_said_once() {
        let mut r = StreamRequests::default();
        let mut sent = vec![r.start([ODOMETRY, HEARTBEAT], 0.0)];
        let mut told = Vec::new();
        let mut wall = 0.0;
        while r.pending() == 2 {
            wall += 0.05;
            let (trouble, send) = r.poll(wall);
            told.extend(trouble);
            sent.extend(send.map(Some));
        }
        // TRIES sends of ODOMETRY ACK_TIMEOUT_S apart, then HEARTBEAT goes.
        let odometry = sent.iter().filter(|s| **s == Some(ODOMETRY)).count();
        assert_eq!(odometry, TRIES as usize);
        assert_eq!(sent.last(), Some(&Some(HEARTBEAT)));
        assert!(
            (wall - TRIES as f64 * ACK_TIMEOUT_S).abs() < 0.051,
            "{wall}"
        );
        assert_eq!(told, vec![Trouble::Unanswered { message_id: 331 }]);

        // The next round gives up on it again, but says nothing more.
        r.start([ODOMETRY], wall);
        let mut again = Vec::new();
        while r.pending() > 0 {
            wall += 0.05;
            again.extend(r.poll(wall).0);
        }
        assert!(again.is_empty(), "{again:?}");
    }

    #[test]
    fn a_refusal_is_an_answer_named_by_its_message_and_said_once() {
        let mut r = StreamRequests::default();
        r.start([HEARTBEAT, ODOMETRY], 0.0);
        let refused = Trouble::Refused {
            message_id: 0,
            result: MavResult::MAV_RESULT_FAILED,
        };
        assert_eq!(
            r.answered(MavResult::MAV_RESULT_FAILED, 0.01),
            (Some(refused), Some(ODOMETRY))
        );
        assert_eq!(
            r.answered(MavResult::MAV_RESULT_ACCEPTED, 0.02),
            (None, None)
        );
        r.start([HEARTBEAT], 2.0);
        assert_eq!(r.answered(MavResult::MAV_RESULT_FAILED, 2.01), (None, None));
    }

    #[test]
    fn a_new_round_replaces_what_is_left_of_the_last() {
        let mut r = StreamRequests::default();
        r.start([ODOMETRY, HEARTBEAT], 0.0);
        assert_eq!(r.start([HEARTBEAT], 0.1), Some(HEARTBEAT));
        assert_eq!(r.pending(), 1);
        assert_eq!(
            r.answered(MavResult::MAV_RESULT_ACCEPTED, 0.2),
            (None, None)
        );
    }
}
