//! The simulated drive's CiA 402 profile (cyclic synchronous position), for an axis configured
//! with [`DriveProfile::Cia402Csp`]: a drive that speaks no binary interpreter.
//!
//! - The state machine of [`crate::cia402::State`], driven by the controlword (by SDO or RPDO1);
//!   the motor is on in operation enabled and while a quick stop brakes. A quick stop (by
//!   controlword or by the heartbeat consumer) brakes at the largest deceleration, then goes to
//!   switch on disabled (quick stop option code 2). A drive fault goes to fault; a fault reset
//!   (rising edge of bit 7) leaves it once the fault is healed.
//! - RPDO1 (controlword, target position) and TPDO1 (statusword, position) as mapped by SDO,
//!   each PDO only while its COB-ID entry is valid; mapping entries only while the PDO's
//!   sub-index 0 is 0 (else abort 0x06040043).
//! - CSP (mode 8): RPDO1 is synchronous: what arrived since the last SYNC is taken over at the
//!   next, and the drive moves from where its reference is to the target linearly across one
//!   communication cycle period (0x1006; one tick if 0): a target written after SYNC k is reached
//!   at SYNC k + 2.
//! - Homing (mode 6, started by bit 4's rising edge): methods 17 to 30 search the home switch
//!   (the light barrier: its edge met turning positive; an axis that starts inside it backs out
//!   first) at 0x6099:1 counts/s, within one and a half turns; methods 35 and 37 take the current
//!   position. Home is position 0x607C. Any other method, or no switch found, sets homing error.
//! - 0x60FD bit 2 is the light barrier.

use super::*;
use crate::cia402::{self, State};

/// What a homing run is doing.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum Homing {
    /// No homing since the last start.
    Idle,
    /// Searching: backing out of the switch first (`backing`), from true position `from`.
    Searching { backing: bool, from: f64 },
    /// Home found.
    Attained,
    /// Homing failed.
    Error,
}

/// The CiA 402 state of a CSP axis.
#[derive(Debug, Clone)]
pub(super) struct Csp {
    pub(super) state: State,
    pub(super) controlword: u16,
    pub(super) mode: i8,
    /// 0x607A as last written, in reported counts.
    pub(super) target: i32,
    /// An RPDO1 received since the last SYNC: (controlword, target).
    pub(super) rpdo: Option<(u16, i32)>,
    pub(super) cycle_us: u32,
    pub(super) rpdo_cob: u32,
    pub(super) rpdo_transmission: u32,
    pub(super) rpdo_mapping: [u32; 3],
    pub(super) tpdo_cob: u32,
    pub(super) homing_method: i8,
    pub(super) homing_speed: u32,
    pub(super) home_offset: i32,
    pub(super) homing: Homing,
}

impl Csp {
    pub(super) fn new(node: u8) -> Self {
        Csp {
            state: State::SwitchOnDisabled,
            controlword: 0,
            mode: 0,
            target: 0,
            rpdo: None,
            cycle_us: 0,
            rpdo_cob: (cia402::RPDO1_BASE + node as u16) as u32 | cia402::PDO_DISABLED,
            rpdo_transmission: 255,
            rpdo_mapping: [0; 3],
            tpdo_cob: (canopen::TPDO1_BASE + node as u16) as u32,
            homing_method: 0,
            homing_speed: 20_000,
            home_offset: 0,
            homing: Homing::Idle,
        }
    }
}

/// SDO abort: the PDO's mapping cannot be changed while it is enabled.
const ABORT_INCOMPATIBLE: u32 = 0x0604_0043;
/// SDO abort: the object cannot be mapped to the PDO.
const ABORT_NOT_MAPPABLE: u32 = 0x0604_0041;

impl Axis {
    pub(super) fn is_csp(&self) -> bool {
        self.csp.is_some()
    }

    /// Moves the state machine to `state`, switching the motor with it.
    pub(super) fn set_state(&mut self, state: State) {
        let Some(csp) = self.csp.as_mut() else { return };
        if csp.state == state {
            return;
        }
        csp.state = state;
        let was_on = self.motor_on;
        self.motor_on = state.motor_on();
        if self.motor_on && !was_on {
            // Enabled: hold where the axis is until a target comes.
            self.reference = self.x;
            self.motion = Motion::Hold;
        }
        if !self.motor_on {
            self.motion = Motion::Hold;
        }
        lock(&self.obs).cia402_states.push(state.name());
    }

    /// The statusword: the state, and the mode's bits.
    pub(super) fn statusword(&self) -> u16 {
        let Some(csp) = &self.csp else { return 0 };
        let mut sw = csp.state.statusword() | 0x0200; // bit 9: remote
        match (csp.mode, csp.state) {
            (cia402::MODE_CSP, State::OperationEnabled) => {
                // Bit 12: the drive follows the target.
                sw |= 1 << 12;
                if (csp.target as f64 - self.reported() as f64).abs() <= 20.0 {
                    sw |= cia402::SW_TARGET_REACHED;
                }
            }
            (cia402::MODE_HOMING, _) => match csp.homing {
                Homing::Attained => sw |= cia402::SW_HOMING_ATTAINED | cia402::SW_TARGET_REACHED,
                Homing::Error => sw |= cia402::SW_HOMING_ERROR | cia402::SW_TARGET_REACHED,
                _ => {}
            },
            _ => {}
        }
        sw
    }

    /// Applies controlword `cw` (by SDO, or from an RPDO1 at SYNC).
    pub(super) fn apply_controlword(&mut self, cw: u16) {
        let Some(csp) = self.csp.as_mut() else { return };
        let previous = csp.controlword;
        csp.controlword = cw;
        let faulted = matches!(self.fault, SimFault::DriveFault(_));
        let before = csp.state;
        let after = before.after(previous, cw, faulted);
        if after == State::QuickStopActive && before == State::OperationEnabled {
            self.motion = Motion::QuickStop;
        }
        self.set_state(after);
        // Homing starts on bit 4's rising edge in operation enabled.
        let Some(csp) = self.csp.as_ref() else { return };
        let start = cw & cia402::CW_HOMING_START != 0 && previous & cia402::CW_HOMING_START == 0;
        if start && csp.mode == cia402::MODE_HOMING && csp.state == State::OperationEnabled {
            self.start_homing();
        }
    }

    fn start_homing(&mut self) {
        let (method, offset) = match &self.csp {
            Some(c) => (c.homing_method, c.home_offset),
            None => return,
        };
        let homing = match method {
            17..=30 if self.cfg.light_barrier.is_some() => {
                Homing::Searching { backing: self.barrier_dark(), from: self.x }
            }
            35 | 37 => {
                self.px_offset = offset as f64 - self.x.floor();
                Homing::Attained
            }
            _ => Homing::Error,
        };
        if let Some(c) = self.csp.as_mut() {
            c.homing = homing;
        }
    }

    /// One homing step of the position loop (called from the tick, before the motor).
    pub(super) fn homing_tick(&mut self) {
        let Some(csp) = self.csp.as_ref() else { return };
        let Homing::Searching { backing, from } = csp.homing else { return };
        if !self.motor_on || csp.mode != cia402::MODE_HOMING {
            return;
        }
        let speed = csp.homing_speed as f64;
        let offset = csp.home_offset;
        let dark = self.barrier_dark();
        let period = self.cfg.light_barrier.map_or(0.0, |b| b.period);
        let next = if backing {
            if dark {
                self.reference -= speed * LOOP_PERIOD;
                Homing::Searching { backing, from }
            } else {
                Homing::Searching { backing: false, from: self.x }
            }
        } else if dark {
            // The edge: home is here (the drive latches the position at the switch's edge).
            self.px_offset = offset as f64 - self.x.floor();
            self.reference = self.x;
            Homing::Attained
        } else {
            self.reference += speed * LOOP_PERIOD;
            Homing::Searching { backing, from }
        };
        let next = match next {
            Homing::Searching { from, .. } if (self.x - from).abs() > 1.5 * period => Homing::Error,
            n => n,
        };
        if let Some(c) = self.csp.as_mut() {
            c.homing = next;
        }
    }

    /// At a SYNC: a synchronous RPDO1 takes effect, and in CSP the move to the target begins.
    pub(super) fn csp_sync(&mut self) {
        let Some(csp) = self.csp.as_mut() else { return };
        let rpdo = csp.rpdo.take();
        if let Some((cw, target)) = rpdo {
            csp.target = target;
            self.apply_controlword(cw);
            lock(&self.obs).csp_rpdos += 1;
        }
        let Some(csp) = self.csp.as_ref() else { return };
        {
            let mut o = lock(&self.obs);
            o.csp_syncs += 1;
            if rpdo.is_some() {
                o.csp_last_target = Some(csp.target);
            }
        }
        if csp.state != State::OperationEnabled || csp.mode != cia402::MODE_CSP || self.motion == Motion::QuickStop {
            return;
        }
        let steps = (csp.cycle_us / TICK_US as u32).max(1);
        let to = csp.target as f64 - self.px_offset;
        self.motion = Motion::Csp { from: self.reference, to, step: 0, steps };
    }

    /// A quick stop braked to standstill: CSP drives go to switch on disabled.
    pub(super) fn quick_stop_ended(&mut self) {
        if self.csp.as_ref().is_some_and(|c| c.state == State::QuickStopActive) {
            self.set_state(State::SwitchOnDisabled);
        }
    }

    /// An RPDO1 frame for this axis.
    pub(super) fn receive_rpdo1(&mut self, f: &CanFrame) {
        let Some(csp) = self.csp.as_mut() else { return };
        let valid = csp.rpdo_cob & cia402::PDO_DISABLED == 0
            && csp.rpdo_mapping == [2, cia402::MAP_CONTROLWORD, cia402::MAP_TARGET_POSITION];
        if !valid || self.state != NmtState::Operational {
            return;
        }
        if let Some(r) = cia402::parse_rpdo1(f) {
            if csp.rpdo_transmission <= 240 {
                csp.rpdo = Some(r);
            } else {
                // Event-driven: at once.
                csp.target = r.1;
                self.apply_controlword(r.0);
            }
        }
    }

    /// The TPDO1 a SYNC makes this CSP axis send, if mapped and enabled.
    pub(super) fn csp_tpdo1(&self) -> Option<CanFrame> {
        let csp = self.csp.as_ref()?;
        let mapped = self.mapping[0] == 2
            && self.mapping[1..3] == [cia402::MAP_STATUSWORD, canopen::MAP_POSITION_ACTUAL]
            && self.transmission == 1
            && csp.tpdo_cob & cia402::PDO_DISABLED == 0;
        (mapped && self.state == NmtState::Operational)
            .then(|| cia402::tpdo1(self.cfg.node, self.statusword(), self.reported() as i32))
    }

    /// The SDO download of a CSP axis's object, or `None` for the objects both profiles share.
    pub(super) fn csp_download(&mut self, index: u16, sub: u8, value: u32) -> Option<Result<(), u32>> {
        let node = self.cfg.node;
        let x = self.x;
        let csp = self.csp.as_mut()?;
        let rpdo_enabled = csp.rpdo_mapping[0] != 0;
        let result = match (index, sub) {
            (cia402::RPDO1_COMM, 1) => {
                if value & 0x7FF != (cia402::RPDO1_BASE + node as u16) as u32 {
                    Err(canopen::ABORT_RANGE)
                } else {
                    csp.rpdo_cob = value;
                    Ok(())
                }
            }
            (cia402::RPDO1_COMM, 2) => {
                csp.rpdo_transmission = value;
                Ok(())
            }
            (cia402::RPDO1_MAPPING, 0) => {
                let ok = value == 0
                    || (value == 2 && csp.rpdo_mapping[1..] == [cia402::MAP_CONTROLWORD, cia402::MAP_TARGET_POSITION]);
                if ok {
                    csp.rpdo_mapping[0] = value;
                    Ok(())
                } else {
                    Err(ABORT_NOT_MAPPABLE)
                }
            }
            (cia402::RPDO1_MAPPING, 1 | 2) if rpdo_enabled => Err(ABORT_INCOMPATIBLE),
            (cia402::RPDO1_MAPPING, 1 | 2) => {
                csp.rpdo_mapping[sub as usize] = value;
                Ok(())
            }
            (canopen::TPDO1_COMM, 1) => {
                if value & 0x7FF != (canopen::TPDO1_BASE + node as u16) as u32 {
                    Err(canopen::ABORT_RANGE)
                } else {
                    csp.tpdo_cob = value;
                    Ok(())
                }
            }
            (canopen::TPDO1_MAPPING, 0) => {
                let ok = value == 0
                    || (value == 2 && self.mapping[1..3] == [cia402::MAP_STATUSWORD, canopen::MAP_POSITION_ACTUAL]);
                if ok {
                    self.mapping[0] = value;
                    Ok(())
                } else {
                    Err(ABORT_NOT_MAPPABLE)
                }
            }
            (canopen::TPDO1_MAPPING, 1 | 2) if self.mapping[0] != 0 => Err(ABORT_INCOMPATIBLE),
            (canopen::TPDO1_MAPPING, 1 | 2) => {
                self.mapping[sub as usize] = value;
                Ok(())
            }
            (canopen::TPDO1_MAPPING, 3) => Err(canopen::ABORT_NO_SUBINDEX),
            (cia402::COMM_CYCLE_PERIOD, 0) => {
                csp.cycle_us = value;
                Ok(())
            }
            (cia402::CONTROLWORD, 0) => {
                self.apply_controlword(value as u16);
                Ok(())
            }
            (cia402::MODES_OF_OPERATION, 0) => {
                let mode = value as u8 as i8;
                if mode == cia402::MODE_CSP || mode == cia402::MODE_HOMING {
                    csp.mode = mode;
                    if mode == cia402::MODE_HOMING {
                        csp.homing = Homing::Idle;
                    }
                    // A change of mode holds the axis where it is.
                    self.reference = x;
                    if self.motion != Motion::QuickStop {
                        self.motion = Motion::Hold;
                    }
                    Ok(())
                } else {
                    Err(canopen::ABORT_RANGE)
                }
            }
            (cia402::TARGET_POSITION, 0) => {
                csp.target = value as i32;
                Ok(())
            }
            (cia402::HOMING_METHOD, 0) => {
                csp.homing_method = value as u8 as i8;
                Ok(())
            }
            (cia402::HOMING_SPEEDS, 1) => {
                csp.homing_speed = value;
                Ok(())
            }
            (cia402::HOME_OFFSET, 0) => {
                csp.home_offset = value as i32;
                Ok(())
            }
            (cia402::STATUSWORD | cia402::MODES_DISPLAY | cia402::POSITION_ACTUAL | cia402::DIGITAL_INPUTS, 0) => {
                Err(canopen::ABORT_READ_ONLY)
            }
            (cia402::RPDO1_COMM | cia402::RPDO1_MAPPING | cia402::HOMING_SPEEDS, _) => Err(canopen::ABORT_NO_SUBINDEX),
            _ => return None,
        };
        Some(result)
    }

    /// The SDO upload (value, size in bytes) of a CSP axis's object, or `None` for the objects
    /// both profiles share.
    pub(super) fn csp_upload(&self, index: u16, sub: u8) -> Option<Result<(u32, u8), u32>> {
        let csp = self.csp.as_ref()?;
        let value = match (index, sub) {
            (cia402::RPDO1_COMM, 0) => (2, 1),
            (cia402::RPDO1_COMM, 1) => (csp.rpdo_cob, 4),
            (cia402::RPDO1_COMM, 2) => (csp.rpdo_transmission, 1),
            (cia402::RPDO1_MAPPING, 0) => (csp.rpdo_mapping[0], 1),
            (cia402::RPDO1_MAPPING, 1 | 2) => (csp.rpdo_mapping[sub as usize], 4),
            (canopen::TPDO1_COMM, 1) => (csp.tpdo_cob, 4),
            (canopen::TPDO1_MAPPING, 3) => return Some(Err(canopen::ABORT_NO_SUBINDEX)),
            (cia402::COMM_CYCLE_PERIOD, 0) => (csp.cycle_us, 4),
            (cia402::CONTROLWORD, 0) => (csp.controlword as u32, 2),
            (cia402::STATUSWORD, 0) => (self.statusword() as u32, 2),
            (cia402::MODES_OF_OPERATION, 0) => (csp.mode as u8 as u32, 1),
            (cia402::MODES_DISPLAY, 0) => (csp.mode as u8 as u32, 1),
            (cia402::TARGET_POSITION, 0) => (csp.target as u32, 4),
            (cia402::HOMING_METHOD, 0) => (csp.homing_method as u8 as u32, 1),
            (cia402::HOMING_SPEEDS, 0) => (2, 1),
            (cia402::HOMING_SPEEDS, 1) => (csp.homing_speed, 4),
            (cia402::HOMING_SPEEDS, 2) => (csp.homing_speed / 10, 4),
            (cia402::HOME_OFFSET, 0) => (csp.home_offset as u32, 4),
            (cia402::DIGITAL_INPUTS, 0) => (if self.barrier_dark() { cia402::DI_HOME_SWITCH } else { 0 }, 4),
            (cia402::RPDO1_COMM | cia402::RPDO1_MAPPING | cia402::HOMING_SPEEDS, _) => {
                return Some(Err(canopen::ABORT_NO_SUBINDEX))
            }
            _ => return None,
        };
        Some(Ok(value))
    }
}
