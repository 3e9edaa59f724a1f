//! The simulated drive's binary interpreter (SimplIQ commands) and SDO server.

use super::*;

/// CiA's vendor id of Elmo Motion Control (identity object 0x1018:1).
pub const ELMO_VENDOR_ID: u32 = 0x0000_009A;
/// The simulated drive's product code (0x1018:2): "MPRD" in ASCII, not an Elmo product.
pub const SIM_PRODUCT_CODE: u32 = 0x4D50_5244;
/// The simulated drive's revision number (0x1018:3).
pub const SIM_REVISION: u32 = 0x0001_0000;

impl Axis {
    pub(super) fn status(&self) -> i32 {
        let mut sr = 0;
        if self.motor_on {
            sr |= elmo::SR_MOTOR_ON;
        }
        if self.motion != Motion::Hold || self.begin_at.is_some() {
            sr |= elmo::SR_MOVING;
        }
        if matches!(self.fault, SimFault::DriveFault(_)) {
            sr |= elmo::SR_FAULT;
        }
        sr
    }

    pub(super) fn refuse(&mut self, r: &Request, code: i32) -> Answer {
        self.error_code = code;
        Answer { mnemonic: r.mnemonic, index: r.index, value: Value::Int(code), error: true }
    }

    /// Executes one binary-interpreter request at true time `t`.
    pub(super) fn interpret(&mut self, r: &Request, t: Instant) -> Answer {
        let ok = |value: Value| Answer { mnemonic: r.mnemonic, index: r.index, value, error: false };
        let echo = r.value.unwrap_or(Value::Int(0));
        let int = r.value.map(Value::as_int);
        let idx = r.index as usize;
        match (r.mnemonic, int) {
            (elmo::MO, Some(on)) => {
                if on != 0 && matches!(self.fault, SimFault::DriveFault(_)) {
                    return self.refuse(r, elmo::EC_MOTOR_OFF);
                }
                self.motor_on = on != 0;
                self.motion = Motion::Hold;
                self.table = None;
                self.reference = self.x;
                lock(&self.obs).pt_running = false;
                ok(echo)
            }
            (elmo::MO, None) => ok(Value::Int(self.motor_on as i32)),
            (elmo::PX, Some(p)) => {
                self.px_offset = p as f64 - self.x.floor();
                ok(echo)
            }
            (elmo::PX, None) => ok(Value::Int(self.reported() as i32)),
            (elmo::UM, Some(m)) => {
                if self.motor_on {
                    return self.refuse(r, elmo::EC_MOTOR_ON);
                }
                self.unit_mode = m;
                ok(echo)
            }
            (elmo::UM, None) => ok(Value::Int(self.unit_mode)),
            (elmo::MP, Some(v)) => {
                let valid = match idx {
                    1 | 2 => (1..=MAX_ROWS as i32).contains(&v),
                    3 => v == 0 || v == 1,
                    4 => (1..=256).contains(&v),
                    _ => return self.refuse(r, elmo::EC_BAD_INDEX),
                };
                if !valid {
                    return self.refuse(r, elmo::EC_RANGE);
                }
                if self.table.is_some() {
                    return self.refuse(r, elmo::EC_MOTOR_ON);
                }
                self.mp[idx] = v;
                ok(echo)
            }
            (elmo::MP, None) if (1..=4).contains(&idx) => ok(Value::Int(self.mp[idx])),
            (elmo::QP, Some(v)) if (1..=MAX_ROWS).contains(&idx) => {
                self.rows[idx] = v;
                self.fresh[idx] = true;
                self.tail = self.next_row(idx);
                ok(echo)
            }
            (elmo::QP, None) if (1..=MAX_ROWS).contains(&idx) => ok(Value::Int(self.rows[idx])),
            (elmo::QP, _) => self.refuse(r, elmo::EC_BAD_INDEX),
            (elmo::PT, Some(row)) => {
                if !(1..=MAX_ROWS as i32).contains(&row) {
                    return self.refuse(r, elmo::EC_RANGE);
                }
                self.start_row = row as usize;
                self.pending = Some(Motion::Table);
                ok(echo)
            }
            (elmo::JV, Some(v)) => {
                self.jog_speed = v as f64;
                self.pending = Some(Motion::Jog { speed: v as f64 });
                ok(echo)
            }
            (elmo::SP, Some(v)) => {
                self.ptp_speed = v as f64;
                ok(echo)
            }
            (elmo::PA, Some(p)) => {
                self.pending = Some(Motion::PointToPoint { target: p as f64 - self.px_offset, speed: self.ptp_speed });
                ok(echo)
            }
            (elmo::BG, _) => {
                if !self.motor_on {
                    return self.refuse(r, elmo::EC_MOTOR_OFF);
                }
                self.reference = self.x;
                self.begin(t);
                ok(echo)
            }
            (elmo::BT, Some(at)) => {
                if !self.motor_on {
                    return self.refuse(r, elmo::EC_MOTOR_OFF);
                }
                self.reference = self.x;
                self.begin_at = Some(at as u32);
                ok(echo)
            }
            (elmo::ST, _) => {
                self.motion = Motion::Hold;
                self.table = None;
                self.pending = None;
                self.begin_at = None;
                lock(&self.obs).pt_running = false;
                ok(echo)
            }
            (elmo::SR, None) => ok(Value::Int(self.status())),
            (elmo::EC, None) => ok(Value::Int(self.error_code)),
            (elmo::IP, None) => ok(Value::Int(if self.barrier_dark() { elmo::IP_LIGHT_BARRIER } else { 0 })),
            (elmo::TM, Some(v)) if idx == 0 => {
                self.clock.set(t, v as u32 as f64);
                ok(echo)
            }
            (elmo::TM, None) if idx == 0 => ok(Value::Int(self.clock.at(t) as i64 as u32 as i32)),
            (elmo::TM, None) if idx == 1 => match self.latched {
                Some(l) => ok(Value::Int(l as i64 as u32 as i32)),
                None => self.refuse(r, elmo::EC_RANGE),
            },
            _ => self.refuse(r, elmo::EC_BAD_COMMAND),
        }
    }

    pub(super) fn sdo(&mut self, req: SdoRequest) -> CanFrame {
        let node = self.cfg.node;
        match req {
            SdoRequest::Download { index, sub, value } => {
                match self.csp_download(index, sub, value) {
                    Some(Ok(())) => return canopen::sdo_download_ok(node, index, sub),
                    Some(Err(code)) => return canopen::sdo_abort(node, index, sub, code),
                    None => {}
                }
                let slot = match (index, sub) {
                    (canopen::TPDO1_MAPPING, 0..=3) => &mut self.mapping[sub as usize],
                    (canopen::TPDO1_COMM, 2) => &mut self.transmission,
                    (canopen::HEARTBEAT_TIME, 0) => &mut self.heartbeat_ms,
                    (canopen::HEARTBEAT_CONSUMER, 1) => {
                        // A new entry: monitoring begins with the next heartbeat heard.
                        self.heard = None;
                        &mut self.consumer_entry
                    }
                    (0x1000 | 0x1001 | canopen::IDENTITY, _)
                    | (canopen::HEARTBEAT_CONSUMER, 0)
                    | (canopen::TPDO1_COMM, 0 | 1) => {
                        return canopen::sdo_abort(node, index, sub, canopen::ABORT_READ_ONLY)
                    }
                    (canopen::TPDO1_MAPPING | canopen::TPDO1_COMM | canopen::HEARTBEAT_CONSUMER, _) => {
                        return canopen::sdo_abort(node, index, sub, canopen::ABORT_NO_SUBINDEX)
                    }
                    _ => return canopen::sdo_abort(node, index, sub, canopen::ABORT_NO_OBJECT),
                };
                *slot = value;
                canopen::sdo_download_ok(node, index, sub)
            }
            SdoRequest::Upload { index, sub } => {
                match self.csp_upload(index, sub) {
                    Some(Ok((value, size))) => return canopen::sdo_upload_sized(node, index, sub, value, size),
                    Some(Err(code)) => return canopen::sdo_abort(node, index, sub, code),
                    None => {}
                }
                // (value, size in bytes): the object's own type, as a CiA 301 device indicates it.
                let (value, size) = match (index, sub) {
                    (0x1000, 0) => (0x0002_0192, 4), // device type: DS402 servo drive
                    (0x1001, 0) => (matches!(self.fault, SimFault::DriveFault(_)) as u32, 1), // error register
                    (canopen::TPDO1_MAPPING, 0) => (self.mapping[0], 1),
                    (canopen::TPDO1_MAPPING, 1..=3) => (self.mapping[sub as usize], 4),
                    (canopen::TPDO1_COMM, 0) => (2, 1),
                    (canopen::TPDO1_COMM, 1) => ((canopen::TPDO1_BASE + node as u16) as u32, 4),
                    (canopen::TPDO1_COMM, 2) => (self.transmission, 1),
                    (canopen::HEARTBEAT_TIME, 0) => (self.heartbeat_ms, 2),
                    (canopen::HEARTBEAT_CONSUMER, 0) => (1, 1),
                    (canopen::HEARTBEAT_CONSUMER, 1) => (self.consumer_entry, 4),
                    (canopen::IDENTITY, 0) => (4, 1),
                    (canopen::IDENTITY, 1) => (ELMO_VENDOR_ID, 4),
                    (canopen::IDENTITY, 2) => (SIM_PRODUCT_CODE, 4),
                    (canopen::IDENTITY, 3) => (SIM_REVISION, 4),
                    (canopen::IDENTITY, 4) => (node as u32, 4),
                    (
                        canopen::TPDO1_MAPPING | canopen::TPDO1_COMM | canopen::HEARTBEAT_CONSUMER | canopen::IDENTITY,
                        _,
                    ) => return canopen::sdo_abort(node, index, sub, canopen::ABORT_NO_SUBINDEX),
                    (0x6064, 0) => (self.reported() as i32 as u32, 4),
                    _ => return canopen::sdo_abort(node, index, sub, canopen::ABORT_NO_OBJECT),
                };
                canopen::sdo_upload_sized(node, index, sub, value, size)
            }
        }
    }

    pub(super) fn tpdo_enabled(&self) -> bool {
        self.state == NmtState::Operational
            && self.transmission == 1
            && self.mapping[0] == 3
            && self.mapping[1..] == [canopen::MAP_POSITION_ACTUAL, canopen::MAP_PT_HEAD, canopen::MAP_PT_TAIL]
    }
}
