//! CiA 402 (drives and motion control) as mprd drives it: the objects of cyclic synchronous
//! position (CSP) and of homing, the controlword's commands, the statusword's states and the
//! state machine between them, and the PDO mappings by SDO. Pure codecs, shared by the driver
//! and the simulated CSP drive.
//!
//! Mapping (written by SDO in pre-operational, each PDO disabled while it is remapped):
//! - RPDO1 (COB-ID 0x200 + node, transmission type 1: taken over at the next SYNC): controlword
//!   0x6040 (16 bit) and target position 0x607A (32 bit);
//! - TPDO1 (COB-ID 0x180 + node, sent on every SYNC): statusword 0x6041 (16 bit) and position
//!   actual value 0x6064 (32 bit).

use crate::canopen::{self, TPDO1_BASE, TPDO1_COMM, TPDO1_MAPPING};
use crate::frame::CanFrame;

/// Communication cycle period (µs): the drive interpolates a target across it.
pub const COMM_CYCLE_PERIOD: u16 = 0x1006;
/// RPDO1 communication parameters (sub 1: COB-ID, sub 2: transmission type).
pub const RPDO1_COMM: u16 = 0x1400;
/// RPDO1 mapping.
pub const RPDO1_MAPPING: u16 = 0x1600;
/// Controlword.
pub const CONTROLWORD: u16 = 0x6040;
/// Statusword.
pub const STATUSWORD: u16 = 0x6041;
/// Modes of operation (i8).
pub const MODES_OF_OPERATION: u16 = 0x6060;
/// Modes of operation display (i8).
pub const MODES_DISPLAY: u16 = 0x6061;
/// Position actual value (counts).
pub const POSITION_ACTUAL: u16 = 0x6064;
/// Target position (counts).
pub const TARGET_POSITION: u16 = 0x607A;
/// Home offset (counts): the position the drive reports at its home after homing.
pub const HOME_OFFSET: u16 = 0x607C;
/// Homing method (i8).
pub const HOMING_METHOD: u16 = 0x6098;
/// Homing speeds (sub 1: searching for the switch, counts/s).
pub const HOMING_SPEEDS: u16 = 0x6099;
/// Digital inputs (bit 2: home switch, here the steering's light barrier).
pub const DIGITAL_INPUTS: u16 = 0x60FD;
/// The home-switch bit of the digital inputs.
pub const DI_HOME_SWITCH: u32 = 1 << 2;

/// RPDO1's COB-IDs.
pub const RPDO1_BASE: u16 = 0x200;
/// Bit 31 of a PDO's COB-ID entry: the PDO is disabled.
pub const PDO_DISABLED: u32 = 1 << 31;

/// Mode of operation: cyclic synchronous position.
pub const MODE_CSP: i8 = 8;
/// Mode of operation: homing.
pub const MODE_HOMING: i8 = 6;

/// Mapping entry: controlword, 16 bit.
pub const MAP_CONTROLWORD: u32 = 0x6040_0010;
/// Mapping entry: target position, 32 bit.
pub const MAP_TARGET_POSITION: u32 = 0x607A_0020;
/// Mapping entry: statusword, 16 bit.
pub const MAP_STATUSWORD: u32 = 0x6041_0010;

/// Controlword "shutdown" (to ready to switch on).
pub const CW_SHUTDOWN: u16 = 0x0006;
/// Controlword "switch on" (to switched on).
pub const CW_SWITCH_ON: u16 = 0x0007;
/// Controlword "enable operation" (to operation enabled).
pub const CW_ENABLE_OPERATION: u16 = 0x000F;
/// Controlword "disable voltage" (to switch on disabled).
pub const CW_DISABLE_VOLTAGE: u16 = 0x0000;
/// Controlword "quick stop" (from operation enabled: quick stop active, then switch on disabled).
pub const CW_QUICK_STOP: u16 = 0x0002;
/// Controlword bit 7: fault reset, on its rising edge.
pub const CW_FAULT_RESET: u16 = 0x0080;
/// Controlword bit 4 in homing mode: homing operation start, on its rising edge.
pub const CW_HOMING_START: u16 = 0x0010;

/// Statusword bit 3: fault.
pub const SW_FAULT: u16 = 1 << 3;
/// Statusword bit 10: target reached (homing: the axis stands at home).
pub const SW_TARGET_REACHED: u16 = 1 << 10;
/// Statusword bit 12 in homing mode: homing attained.
pub const SW_HOMING_ATTAINED: u16 = 1 << 12;
/// Statusword bit 13 in homing mode: homing error.
pub const SW_HOMING_ERROR: u16 = 1 << 13;

/// The states of CiA 402's drive state machine.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum State {
    /// Not ready to switch on (initialising).
    NotReadyToSwitchOn,
    /// Switch on disabled.
    #[default]
    SwitchOnDisabled,
    /// Ready to switch on.
    ReadyToSwitchOn,
    /// Switched on (power on, no motion).
    SwitchedOn,
    /// Operation enabled: the drive follows its targets.
    OperationEnabled,
    /// Quick stop active: braking.
    QuickStopActive,
    /// Fault reaction active.
    FaultReactionActive,
    /// Fault.
    Fault,
}

impl State {
    /// The state a statusword shows (CiA 402's masks over bits 0–3, 5 and 6).
    pub fn of(statusword: u16) -> State {
        let s = statusword & 0x6F;
        match (statusword & 0x4F, s) {
            (0x00, _) => State::NotReadyToSwitchOn,
            (0x40, _) => State::SwitchOnDisabled,
            (0x0F, _) => State::FaultReactionActive,
            (0x08, _) => State::Fault,
            (_, 0x21) => State::ReadyToSwitchOn,
            (_, 0x23) => State::SwitchedOn,
            (_, 0x27) => State::OperationEnabled,
            (_, 0x07) => State::QuickStopActive,
            _ => State::Fault,
        }
    }

    /// The state's bits of a statusword (bits 0–3, 5 and 6; bit 4, voltage enabled, where the
    /// power stage has voltage).
    pub fn statusword(self) -> u16 {
        match self {
            State::NotReadyToSwitchOn => 0x0000,
            State::SwitchOnDisabled => 0x0040,
            State::ReadyToSwitchOn => 0x0031,
            State::SwitchedOn => 0x0033,
            State::OperationEnabled => 0x0037,
            State::QuickStopActive => 0x0017,
            State::FaultReactionActive => 0x001F,
            State::Fault => 0x0018,
        }
    }

    /// Whether the motor is powered and controlled in this state.
    pub fn motor_on(self) -> bool {
        matches!(self, State::OperationEnabled | State::QuickStopActive | State::FaultReactionActive)
    }

    /// The state's name, as CiA 402 gives it.
    pub fn name(self) -> &'static str {
        match self {
            State::NotReadyToSwitchOn => "not ready to switch on",
            State::SwitchOnDisabled => "switch on disabled",
            State::ReadyToSwitchOn => "ready to switch on",
            State::SwitchedOn => "switched on",
            State::OperationEnabled => "operation enabled",
            State::QuickStopActive => "quick stop active",
            State::FaultReactionActive => "fault reaction active",
            State::Fault => "fault",
        }
    }

    /// The state after controlword `cw` (the previous one `previous`, for the fault reset's
    /// rising edge), by CiA 402's transitions; `fault_present` keeps a faulted drive in fault.
    /// A quick stop from operation enabled goes to quick stop active: the drive leaves it itself.
    pub fn after(self, previous: u16, cw: u16, fault_present: bool) -> State {
        let shutdown = cw & 0x87 == 0x06;
        let switch_on = cw & 0x8F == 0x07;
        let enable = cw & 0x8F == 0x0F;
        let disable_voltage = cw & 0x82 == 0x00;
        let quick_stop = cw & 0x86 == 0x02;
        match self {
            State::Fault | State::FaultReactionActive => {
                let reset = cw & CW_FAULT_RESET != 0 && previous & CW_FAULT_RESET == 0;
                if self == State::Fault && reset && !fault_present {
                    State::SwitchOnDisabled
                } else {
                    self
                }
            }
            State::NotReadyToSwitchOn => State::SwitchOnDisabled,
            State::SwitchOnDisabled if shutdown => State::ReadyToSwitchOn,
            State::ReadyToSwitchOn if enable => State::OperationEnabled,
            State::ReadyToSwitchOn if switch_on => State::SwitchedOn,
            State::SwitchedOn if enable => State::OperationEnabled,
            State::OperationEnabled if switch_on => State::SwitchedOn,
            State::SwitchedOn | State::OperationEnabled if shutdown => State::ReadyToSwitchOn,
            State::OperationEnabled if quick_stop => State::QuickStopActive,
            State::ReadyToSwitchOn | State::SwitchedOn | State::OperationEnabled | State::QuickStopActive
                if disable_voltage || quick_stop =>
            {
                State::SwitchOnDisabled
            }
            s => s,
        }
    }
}

/// The SDO writes (index, sub, value, size in bytes) that map a CSP drive's PDOs and set its
/// mode and communication cycle period `cycle_us`.
pub fn csp_configuration(node: u8, cycle_us: u32) -> [(u16, u8, u32, u8); 15] {
    let rpdo = (RPDO1_BASE + node as u16) as u32;
    let tpdo = (TPDO1_BASE + node as u16) as u32;
    [
        (RPDO1_COMM, 1, rpdo | PDO_DISABLED, 4),
        (RPDO1_MAPPING, 0, 0, 1),
        (RPDO1_MAPPING, 1, MAP_CONTROLWORD, 4),
        (RPDO1_MAPPING, 2, MAP_TARGET_POSITION, 4),
        (RPDO1_MAPPING, 0, 2, 1),
        (RPDO1_COMM, 2, 1, 1),
        (RPDO1_COMM, 1, rpdo, 4),
        (TPDO1_COMM, 1, tpdo | PDO_DISABLED, 4),
        (TPDO1_MAPPING, 0, 0, 1),
        (TPDO1_MAPPING, 1, MAP_STATUSWORD, 4),
        (TPDO1_MAPPING, 2, canopen::MAP_POSITION_ACTUAL, 4),
        (TPDO1_MAPPING, 0, 2, 1),
        (TPDO1_COMM, 2, 1, 1),
        (TPDO1_COMM, 1, tpdo, 4),
        (COMM_CYCLE_PERIOD, 0, cycle_us, 4),
    ]
}

/// The RPDO1 of `node`: controlword and target position (counts).
pub fn rpdo1(node: u8, controlword: u16, target: i32) -> CanFrame {
    let c = controlword.to_le_bytes();
    let t = target.to_le_bytes();
    CanFrame::from_parts(RPDO1_BASE + node as u16, &[c[0], c[1], t[0], t[1], t[2], t[3]])
}

/// Decodes an RPDO1 as mapped here: (controlword, target position).
pub fn parse_rpdo1(f: &CanFrame) -> Option<(u16, i32)> {
    let d = f.data();
    (d.len() == 6).then(|| (u16::from_le_bytes([d[0], d[1]]), i32::from_le_bytes([d[2], d[3], d[4], d[5]])))
}

/// The TPDO1 of a CSP drive: statusword and position actual value (counts).
pub fn tpdo1(node: u8, statusword: u16, position: i32) -> CanFrame {
    let s = statusword.to_le_bytes();
    let p = position.to_le_bytes();
    CanFrame::from_parts(TPDO1_BASE + node as u16, &[s[0], s[1], p[0], p[1], p[2], p[3]])
}

/// Decodes a CSP drive's TPDO1: (statusword, position actual value).
pub fn parse_tpdo1(f: &CanFrame) -> Option<(u16, i32)> {
    let d = f.data();
    (d.len() == 6).then(|| (u16::from_le_bytes([d[0], d[1]]), i32::from_le_bytes([d[2], d[3], d[4], d[5]])))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_state_reads_back_from_its_statusword() {
        for s in [
            State::NotReadyToSwitchOn,
            State::SwitchOnDisabled,
            State::ReadyToSwitchOn,
            State::SwitchedOn,
            State::OperationEnabled,
            State::QuickStopActive,
            State::FaultReactionActive,
            State::Fault,
        ] {
            assert_eq!(State::of(s.statusword()), s, "{}", s.name());
            // Bits outside the state's (remote, target reached, warning) change nothing.
            assert_eq!(State::of(s.statusword() | 0x0680), s, "{}", s.name());
        }
    }

    #[test]
    fn the_enable_sequence_and_its_ways_back() {
        let s = State::SwitchOnDisabled;
        let s = s.after(0, CW_SHUTDOWN, false);
        assert_eq!(s, State::ReadyToSwitchOn);
        let s = s.after(CW_SHUTDOWN, CW_SWITCH_ON, false);
        assert_eq!(s, State::SwitchedOn);
        let s = s.after(CW_SWITCH_ON, CW_ENABLE_OPERATION, false);
        assert_eq!(s, State::OperationEnabled);
        assert_eq!(s.after(CW_ENABLE_OPERATION, CW_QUICK_STOP, false), State::QuickStopActive);
        assert_eq!(s.after(CW_ENABLE_OPERATION, CW_DISABLE_VOLTAGE, false), State::SwitchOnDisabled);
        assert_eq!(s.after(CW_ENABLE_OPERATION, CW_SWITCH_ON, false), State::SwitchedOn);
        // Enable operation does nothing from switch on disabled: shutdown comes first.
        assert_eq!(State::SwitchOnDisabled.after(0, CW_ENABLE_OPERATION, false), State::SwitchOnDisabled);
    }

    #[test]
    fn a_fault_resets_only_on_the_rising_edge_and_once_it_is_gone() {
        let f = State::Fault;
        assert_eq!(f.after(0, CW_FAULT_RESET, true), State::Fault);
        assert_eq!(f.after(CW_FAULT_RESET, CW_FAULT_RESET, false), State::Fault);
        assert_eq!(f.after(0, CW_FAULT_RESET, false), State::SwitchOnDisabled);
        assert_eq!(f.after(0, CW_ENABLE_OPERATION, false), State::Fault);
    }

    #[test]
    fn pdos_round_trip() {
        assert_eq!(parse_rpdo1(&rpdo1(5, CW_ENABLE_OPERATION, -123_456)), Some((CW_ENABLE_OPERATION, -123_456)));
        assert_eq!(rpdo1(5, 0x0F, 1).id(), 0x205);
        assert_eq!(parse_tpdo1(&tpdo1(9, 0x0237, i32::MIN)), Some((0x0237, i32::MIN)));
        let c = csp_configuration(3, 10_000);
        assert_eq!(c[0], (RPDO1_COMM, 1, 0x8000_0203, 4));
        assert_eq!(c[c.len() - 1], (COMM_CYCLE_PERIOD, 0, 10_000, 4));
    }
}
