//! The operator's side of the task: the commands it takes (start, pause, resume, skip,
//! stop) and the session state it publishes for the patient display and the console.

use ar3n_msg::{
    Command, OperatorCommand, Pub, SessionPhase, Sub, TaskState, Text, monotonic_ns, services,
};
use std::collections::VecDeque;

/// Commands in, state out.
pub struct Operator {
    sub: Sub<OperatorCommand>,
    state_pub: Pub<TaskState>,
    pub state: TaskState,
    queue: VecDeque<OperatorCommand>,
    last_pub_ns: u64,
}

/// How often the state goes out when nothing changes: a screen that joins late, or
/// dropped one, has it within this.
const REPUBLISH_NS: u64 = 100_000_000;

impl Operator {
    pub fn new(
        node: &ar3n_msg::iceoryx2::node::Node<ar3n_msg::Svc>,
        operated: bool,
    ) -> Result<Operator, ar3n_msg::PortError> {
        Ok(Operator {
            sub: services::OPERATOR.subscriber(node)?,
            state_pub: services::TASK_STATE.publisher(node)?,
            state: TaskState::idle(operated),
            queue: VecDeque::new(),
            last_pub_ns: 0,
        })
    }

    /// The next command, in the order they came.
    pub fn next_command(&mut self) -> Option<OperatorCommand> {
        while let Ok(Some(c)) = self.sub.receive() {
            let c = *c.payload();
            match c.command() {
                Some(cmd) => {
                    tracing::info!("operator: {cmd}");
                    self.queue.push_back(c);
                }
                None => tracing::warn!("operator: unknown command code {} ignored", c.command),
            }
        }
        self.queue.pop_front()
    }

    /// Puts `c` back to be the next command (one that ends a wait and is for what follows).
    pub fn put_back(&mut self, c: OperatorCommand) {
        self.queue.push_front(c);
    }

    /// Changes the state and publishes it now.
    pub fn set(&mut self, phase: SessionPhase, until_ns: u64) {
        self.state.phase = phase as u32;
        self.state.until_ns = until_ns;
        self.publish();
    }

    /// Says what happened (in the state's message and the log).
    pub fn say(&mut self, message: &str) {
        tracing::info!("{message}");
        self.state.message = Text::new(message);
        self.publish();
    }

    /// A command that does nothing in this phase, said so.
    pub fn ignored(&mut self, c: Command) {
        let phase = self.state.phase().map_or("?", SessionPhase::name);
        self.say(&format!("{c}: nothing to do while {phase}"));
    }

    pub fn publish(&mut self) {
        self.state.seq += 1;
        self.state.t_ns = monotonic_ns();
        self.last_pub_ns = self.state.t_ns;
        let _ = self.state_pub.send_copy(self.state);
    }

    /// Publishes again if nothing went out for a while; connects late joiners.
    pub fn keep_up(&mut self) {
        if monotonic_ns().saturating_sub(self.last_pub_ns) > REPUBLISH_NS {
            ar3n_msg::refresh(&self.state_pub);
            self.publish();
        }
    }
}
