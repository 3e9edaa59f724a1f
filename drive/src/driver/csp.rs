//! The driver's CiA 402 CSP axes (`profile = "cia402_csp"`): PDO mapping, mode and cycle period
//! by SDO; the state machine by controlword (fault reset where the drive is in fault, then
//! shutdown, switch on, enable operation), each step awaited in the statusword within
//! [`DriverConfig::state_timeout`]; homing on the light barrier by the node (the drive jogged by
//! its targets, the barrier read from 0x60FD) or by the drive's own method (0x6098, mode 6); one
//! target per cycle in RPDO1; a quick stop by controlword.

use super::*;
use crate::cia402::{self, State};
use crate::frame::CanFrame;

/// How often a homing or a move to the rest angle polls the drive.
const POLL: Duration = Duration::from_millis(2);

impl<B: CanBus> WheelCellDriver<B> {
    /// The nodes of the CSP axes.
    pub(super) fn csp_nodes(&self) -> impl Iterator<Item = u8> + '_ {
        self.cells.iter().flat_map(|c| [c.steer, c.wheel]).filter(|a| a.is_csp()).map(|a| a.node)
    }

    async fn sdo_read_i32(&mut self, node: u8, index: u16) -> Result<i32, DriverError> {
        Ok(self.bus.sdo_read(node, index, 0, self.cfg.sdo_timeout).await? as i32)
    }

    async fn controlword(&mut self, node: u8, cw: u16) -> Result<(), DriverError> {
        self.bus.sdo_write(node, cia402::CONTROLWORD, 0, cw as u32, 2, self.cfg.sdo_timeout).await?;
        Ok(())
    }

    async fn statusword(&mut self, node: u8) -> Result<u16, DriverError> {
        Ok(self.bus.sdo_read(node, cia402::STATUSWORD, 0, self.cfg.sdo_timeout).await? as u16)
    }

    async fn set_mode(&mut self, node: u8, mode: i8) -> Result<(), DriverError> {
        self.bus.sdo_write(node, cia402::MODES_OF_OPERATION, 0, mode as u8 as u32, 1, self.cfg.sdo_timeout).await?;
        Ok(())
    }

    /// Sets the drive's target to where it stands (so that a SYNC or an enable does not move it).
    async fn hold_where_it_stands(&mut self, node: u8) -> Result<(), DriverError> {
        let here = self.sdo_read_i32(node, cia402::POSITION_ACTUAL).await?;
        self.bus.sdo_write(node, cia402::TARGET_POSITION, 0, here as u32, 4, self.cfg.sdo_timeout).await?;
        Ok(())
    }

    /// Writes controlword `cw` and waits until the statusword shows `want`.
    async fn command_state(&mut self, node: u8, cw: u16, want: State) -> Result<(), DriverError> {
        self.controlword(node, cw).await?;
        let deadline = Instant::now() + self.cfg.state_timeout;
        loop {
            let sw = self.statusword(node).await?;
            let state = State::of(sw);
            if state == want {
                return Ok(());
            }
            if Instant::now() > deadline {
                return Err(DriverError::State(format!(
                    "node {node}: controlword {cw:#06x} left the drive in \"{}\" (statusword {sw:#06x}), not \"{}\", after {:?}",
                    state.name(),
                    want.name(),
                    self.cfg.state_timeout
                )));
            }
            tokio::time::sleep(POLL).await;
        }
    }

    /// Maps the PDOs of the CSP drives, sets CSP mode and the communication cycle period.
    pub(super) async fn configure_csp(&mut self, nodes: &[u8]) -> Result<(), DriverError> {
        let cycle_us = self.cfg.cycle.as_micros().min(u32::MAX as u128) as u32;
        let t = self.cfg.sdo_timeout;
        for &node in nodes {
            for (index, sub, value, size) in cia402::csp_configuration(node, cycle_us) {
                self.bus.sdo_write(node, index, sub, value, size, t).await?;
            }
            self.set_mode(node, cia402::MODE_CSP).await?;
        }
        Ok(())
    }

    /// Brings every CSP drive to operation enabled, holding where it stands: a fault reset if it
    /// is in fault, then shutdown, switch on, enable operation.
    pub(super) async fn enable_csp(&mut self, nodes: &[u8]) -> Result<(), DriverError> {
        for &node in nodes {
            let mut state = State::of(self.statusword(node).await?);
            if matches!(state, State::Fault | State::FaultReactionActive) {
                // The reset acts on bit 7's rising edge.
                self.controlword(node, cia402::CW_DISABLE_VOLTAGE).await?;
                self.command_state(node, cia402::CW_FAULT_RESET, State::SwitchOnDisabled).await.map_err(|e| {
                    DriverError::State(format!("node {node} is in fault and a fault reset did not clear it: {e}"))
                })?;
                state = State::SwitchOnDisabled;
            }
            let mode = self.bus.sdo_read(node, cia402::MODES_DISPLAY, 0, self.cfg.sdo_timeout).await? as u8 as i8;
            if mode != cia402::MODE_CSP {
                return Err(DriverError::State(format!(
                    "node {node}: mode of operation {mode} after setting {} (cyclic synchronous position)",
                    cia402::MODE_CSP
                )));
            }
            self.hold_where_it_stands(node).await?;
            if state == State::OperationEnabled {
                continue;
            }
            self.command_state(node, cia402::CW_SHUTDOWN, State::ReadyToSwitchOn).await?;
            self.command_state(node, cia402::CW_SWITCH_ON, State::SwitchedOn).await?;
            self.command_state(node, cia402::CW_ENABLE_OPERATION, State::OperationEnabled).await?;
        }
        for c in &mut self.cells {
            for a in [&mut c.steer, &mut c.wheel].into_iter().filter(|a| a.is_csp()) {
                a.origin = 0;
            }
        }
        Ok(())
    }

    /// Operation enabled (true) or switched on (false) for every CSP drive.
    pub(super) async fn enable_csp_all(&mut self, on: bool) -> Result<(), DriverError> {
        let nodes: Vec<u8> = self.csp_nodes().collect();
        if on {
            return self.enable_csp(&nodes).await;
        }
        for node in nodes {
            self.command_state(node, cia402::CW_SWITCH_ON, State::SwitchedOn).await?;
        }
        Ok(())
    }

    /// Quick-stops every CSP drive (it brakes, then switches off: switch on disabled). Every
    /// drive is asked, whichever fails; the first failure is returned.
    pub(super) async fn stop_csp(&mut self) -> Result<(), DriverError> {
        let nodes: Vec<u8> = self.csp_nodes().collect();
        let mut first = Ok(());
        for node in nodes {
            if let Err(e) = self.controlword(node, cia402::CW_QUICK_STOP).await {
                first = first.and(Err(e));
            }
        }
        first
    }

    /// Sends SYNC (with the time stamp, for the Elmo axes on the bus) and waits for the CSP
    /// drives' TPDO1s, so that their positions are of this SYNC.
    async fn csp_sync(&mut self) -> Result<Instant, DriverError> {
        let at = self.bus.sync_with_time_stamp().await?;
        let nodes: Vec<u8> = self.csp_nodes().collect();
        let fresh = |b: &DriveBus<B>| nodes.iter().all(|&n| b.node(n).tpdo1.is_some_and(|(_, t)| t >= at));
        self.bus.pump_until(at + self.cfg.cycle / 2, fresh).await?;
        Ok(at)
    }

    /// Homes the CSP steering axes (light barrier or the drive's method, as the model says) and
    /// moves them to their rest angles.
    pub(super) async fn reference_csp(&mut self) -> Result<(), DriverError> {
        let steering: Vec<usize> = (0..self.cells.len()).filter(|&i| self.cells[i].steer.is_csp()).collect();
        if steering.is_empty() {
            return Ok(());
        }
        for &i in &steering {
            let origin = match self.homing {
                SteerHoming::LightBarrier => self.home_on_barrier(i).await?,
                SteerHoming::DriveMethod(method) => self.home_by_drive(i, method).await?,
            };
            self.cells[i].steer.origin = origin;
        }
        self.phase = "moving the steering to its rest angles";
        self.move_csp_steering_to_rest(&steering).await
    }

    /// Jogs steering axis `i` by its targets until the light barrier (0x60FD bit 2) turns
    /// `dark`, in direction `sign`; returns the raw position there.
    async fn jog_until_barrier(&mut self, i: usize, sign: f64, dark: bool) -> Result<i32, DriverError> {
        let (node, k, wheel) = (self.cells[i].steer.node, self.cells[i].steer.counts_per_rad, self.cells[i].id);
        let step = sign * self.cfg.reference_speed * k * self.cfg.cycle.as_secs_f64();
        let limit = 1.5 * TAU * k;
        let start = self.sdo_read_i32(node, cia402::POSITION_ACTUAL).await? as f64;
        let mut target = start;
        let mut next_sync = Instant::now();
        loop {
            let di = self.bus.sdo_read(node, cia402::DIGITAL_INPUTS, 0, self.cfg.sdo_timeout).await?;
            if (di & cia402::DI_HOME_SWITCH != 0) == dark {
                let here = self.sdo_read_i32(node, cia402::POSITION_ACTUAL).await?;
                // Stand there: the target the next SYNC takes over.
                self.bus.send(cia402::rpdo1(node, cia402::CW_ENABLE_OPERATION, here)).await?;
                self.bus.sync_with_time_stamp().await?;
                return Ok(here);
            }
            if (target - start).abs() > limit {
                self.bus.send(cia402::rpdo1(node, cia402::CW_ENABLE_OPERATION, target as i64 as i32)).await?;
                return Err(DriverError::ReferenceNotFound { wheel, node });
            }
            if Instant::now() >= next_sync {
                target += step;
                self.bus.send(cia402::rpdo1(node, cia402::CW_ENABLE_OPERATION, target.round() as i64 as i32)).await?;
                self.bus.sync_with_time_stamp().await?;
                next_sync += self.cfg.cycle;
            }
            tokio::time::sleep_until(next_sync.min(Instant::now() + POLL)).await;
        }
    }

    /// Homes steering axis `i` on its light barrier, as the Elmo axes are: out of the barrier
    /// first if it starts inside, then turning positive to its edge. Returns the raw position of
    /// the edge, the axis's zero.
    async fn home_on_barrier(&mut self, i: usize) -> Result<i32, DriverError> {
        let node = self.cells[i].steer.node;
        let di = self.bus.sdo_read(node, cia402::DIGITAL_INPUTS, 0, self.cfg.sdo_timeout).await?;
        if di & cia402::DI_HOME_SWITCH != 0 {
            self.phase = "backing the steering out of the light barriers";
            self.jog_until_barrier(i, -1.0, false).await?;
        }
        self.phase = "turning the steering towards the light barriers";
        self.jog_until_barrier(i, 1.0, true).await
    }

    /// Homes steering axis `i` by the drive's own homing method `method` (mode 6): the drive's
    /// position is 0 at home afterwards. Returns 0, the axis's zero.
    async fn home_by_drive(&mut self, i: usize, method: i8) -> Result<i32, DriverError> {
        self.phase = "homing the steering by the drives' own method";
        let (node, k, wheel) = (self.cells[i].steer.node, self.cells[i].steer.counts_per_rad, self.cells[i].id);
        let t = self.cfg.sdo_timeout;
        let speed = (self.cfg.reference_speed * k).round().max(1.0) as u32;
        self.bus.sdo_write(node, cia402::HOMING_METHOD, 0, method as u8 as u32, 1, t).await?;
        self.bus.sdo_write(node, cia402::HOMING_SPEEDS, 1, speed, 4, t).await?;
        self.set_mode(node, cia402::MODE_HOMING).await?;
        self.controlword(node, cia402::CW_ENABLE_OPERATION).await?;
        self.controlword(node, cia402::CW_ENABLE_OPERATION | cia402::CW_HOMING_START).await?;
        let deadline = Instant::now() + Duration::from_secs_f64(1.5 * TAU / self.cfg.reference_speed + 1.0);
        let outcome = loop {
            let sw = self.statusword(node).await?;
            if sw & cia402::SW_HOMING_ERROR != 0 {
                break Err(DriverError::State(format!(
                    "wheel {wheel} (steering node {node}): the drive's homing method {method} failed (statusword {sw:#06x})"
                )));
            }
            if sw & cia402::SW_HOMING_ATTAINED != 0 && sw & cia402::SW_TARGET_REACHED != 0 {
                break Ok(());
            }
            if Instant::now() > deadline {
                break Err(DriverError::ReferenceNotFound { wheel, node });
            }
            tokio::time::sleep(POLL).await;
        };
        // Back to CSP, holding where homing ended, whether it succeeded or not.
        self.controlword(node, cia402::CW_ENABLE_OPERATION).await?;
        self.hold_where_it_stands(node).await?;
        self.set_mode(node, cia402::MODE_CSP).await?;
        outcome.map(|_| 0)
    }

    /// Moves the CSP steering axes `steering` (cell indices) to their rest angles at four
    /// times the reference speed, one target step per SYNC, and waits until they stand there.
    async fn move_csp_steering_to_rest(&mut self, steering: &[usize]) -> Result<(), DriverError> {
        let step = 4.0 * self.cfg.reference_speed * self.cfg.cycle.as_secs_f64();
        let mut moves = Vec::with_capacity(steering.len());
        for &i in steering {
            let a = self.cells[i].steer;
            let raw = self.sdo_read_i32(a.node, cia402::POSITION_ACTUAL).await?;
            let goal = self.cells[i].rest * a.counts_per_rad + a.origin as f64;
            moves.push((a.node, raw as f64, goal, step * a.counts_per_rad, raw));
        }
        let deadline = Instant::now() + Duration::from_secs(10);
        loop {
            let mut done = true;
            for m in &mut moves {
                let d = m.2 - m.1;
                m.1 = if d.abs() <= m.3 { m.2 } else { m.1 + m.3 * d.signum() };
                let f = cia402::rpdo1(m.0, cia402::CW_ENABLE_OPERATION, m.1.round() as i64 as i32);
                self.bus.send(f).await?;
                // Standing at the goal: there at two SYNCs in a row.
                let now = self.bus.node(m.0).tpdo1.map_or(m.4, |(t, _)| t.position);
                let near = |p: i32| (p as f64 - m.2).abs() <= 50.0;
                done &= m.1 == m.2 && near(now) && near(m.4);
                m.4 = now;
            }
            let at = self.csp_sync().await?;
            if done {
                return Ok(());
            }
            if Instant::now() > deadline {
                let (node, _, goal, _, _) = moves[0];
                let at_now = self.bus.node(node).tpdo1.map_or(0, |(t, _)| t.position);
                return Err(DriverError::State(format!(
                    "steering node {node} did not reach its rest angle (at {at_now}, target {goal:.0})"
                )));
            }
            tokio::time::sleep_until(at + self.cfg.cycle).await;
        }
    }

    /// Before a start: every CSP axis's target is where it stands.
    pub(super) async fn arm_csp(&mut self) -> Result<(), DriverError> {
        let axes: Vec<(usize, bool, u8, i32)> = self
            .cells
            .iter()
            .enumerate()
            .flat_map(|(i, c)| [(i, true, c.steer), (i, false, c.wheel)])
            .filter(|(_, _, a)| a.is_csp())
            .map(|(i, s, a)| (i, s, a.node, a.origin))
            .collect();
        for (i, steering, node, origin) in axes {
            let here = self.sdo_read_i32(node, cia402::POSITION_ACTUAL).await?.wrapping_sub(origin) as f64;
            let a = if steering { &mut self.cells[i].steer } else { &mut self.cells[i].wheel };
            a.targets = [here, here];
        }
        Ok(())
    }
}

/// The RPDO1 that carries CSP axis `axis`'s next target for `command` (after its delay), and the
/// target noted as the axis's latest.
///
/// A CSP drive moves on its SYNCs, which the node sends `phase` (a fraction of a cycle) after
/// the cycle's boundary on master time, where an Elmo axis's table rows are due. The target sent
/// is therefore the command extrapolated by that fraction of its last step, so that CSP and
/// Elmo axes (and robots) stand where the cycle grid puts them at the same instants.
pub(super) fn next_target(axis: &mut Axis, command: RowCommand, phase: f64) -> CanFrame {
    let last = axis.targets[1];
    let target = match command {
        RowCommand::Position(p) => p,
        RowCommand::Step(d) => last + d,
        RowCommand::Hold => last,
    };
    axis.targets = [last, target];
    let sent = target + phase * (target - last);
    // Positions wrap as the drive's 32-bit counter does.
    let raw = (sent.round() as i64).wrapping_add(axis.origin as i64) as i32;
    cia402::rpdo1(axis.node, cia402::CW_ENABLE_OPERATION, raw)
}
