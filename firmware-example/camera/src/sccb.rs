//! OmniVision sensors over SCCB, their control port, driven by any embedded-hal 1.0
//! [`I2c`] master (up to 400 kHz).
//!
//! SCCB has one quirk against I2C: no repeated start, so a register read is a write of the
//! register address, a stop, then a one-byte read ([`Sensor::read_register`] does exactly
//! that, never `write_read`). Every OmniVision part here is set up the same way: check the
//! product ID, reset all registers, write a table in order, read back the registers the frame
//! size depends on. A [`SensorModel`] holds what differs (IDs, reset, table, read-back list);
//! [`crate::ov7670`] and [`crate::ov7725`] define theirs.

use embedded_hal::delay::DelayNs;
use embedded_hal::i2c::I2c;

/// What differs between sensors in the set-up sequence of [`Sensor::init`].
#[derive(Clone, Copy, Debug)]
pub struct SensorModel {
    /// Name, for logs.
    pub name: &'static str,
    /// 7-bit bus address.
    pub address: u8,
    /// Product ID registers (high, low).
    pub id_registers: (u8, u8),
    /// Their values on this part.
    pub id: (u8, u8),
    /// The register write that resets every register to its default.
    pub reset: (u8, u8),
    /// Time the sensor needs after the reset before it takes register writes.
    pub reset_settle_us: u32,
    /// The set-up, written in order after the reset.
    pub table: &'static [(u8, u8)],
    /// Registers read back after the table, to catch a bus that acknowledges but does not
    /// store (those the frame size and format depend on).
    pub verify: &'static [u8],
}

/// What can go wrong setting up the sensor.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Error<E> {
    /// The bus failed.
    I2c(E),
    /// The device at the address is not the expected sensor.
    WrongSensor {
        /// What the high product-ID register read.
        pid: u8,
        /// What the low one (version) read.
        ver: u8,
    },
    /// A register read back differently than written.
    Verify {
        /// The register.
        reg: u8,
        /// The value written.
        wrote: u8,
        /// The value read back.
        read: u8,
    },
}

/// A sensor of [`SensorModel`] `model` on an I2C bus.
pub struct Sensor<I2C> {
    i2c: I2C,
    address: u8,
    model: &'static SensorModel,
}

impl<I2C: I2c> Sensor<I2C> {
    /// The sensor at the model's address.
    pub fn new(i2c: I2C, model: &'static SensorModel) -> Self {
        Self::with_address(i2c, model, model.address)
    }

    /// The sensor at another 7-bit address (behind an address translator, for example).
    pub fn with_address(i2c: I2C, model: &'static SensorModel, address: u8) -> Self {
        Self {
            i2c,
            address,
            model,
        }
    }

    /// The model this driver was made for.
    pub fn model(&self) -> &'static SensorModel {
        self.model
    }

    /// Gives the bus back.
    pub fn release(self) -> I2C {
        self.i2c
    }

    /// Reads one register the SCCB way: address write, stop, one-byte read.
    pub fn read_register(&mut self, reg: u8) -> Result<u8, Error<I2C::Error>> {
        let mut value = [0u8];
        self.i2c.write(self.address, &[reg]).map_err(Error::I2c)?;
        self.i2c
            .read(self.address, &mut value)
            .map_err(Error::I2c)?;
        Ok(value[0])
    }

    /// Writes one register.
    pub fn write_register(&mut self, reg: u8, value: u8) -> Result<(), Error<I2C::Error>> {
        self.i2c
            .write(self.address, &[reg, value])
            .map_err(Error::I2c)
    }

    /// Checks the product ID.
    pub fn probe(&mut self) -> Result<(), Error<I2C::Error>> {
        let pid = self.read_register(self.model.id_registers.0)?;
        let ver = self.read_register(self.model.id_registers.1)?;
        if (pid, ver) == self.model.id {
            Ok(())
        } else {
            Err(Error::WrongSensor { pid, ver })
        }
    }

    /// Resets every register to its default and waits for the sensor to settle.
    pub fn reset(&mut self, delay: &mut impl DelayNs) -> Result<(), Error<I2C::Error>> {
        let (reg, value) = self.model.reset;
        self.write_register(reg, value)?;
        delay.delay_us(self.model.reset_settle_us);
        Ok(())
    }

    /// Writes `table` in order.
    pub fn write_table(&mut self, table: &[(u8, u8)]) -> Result<(), Error<I2C::Error>> {
        table
            .iter()
            .try_for_each(|&(reg, value)| self.write_register(reg, value))
    }

    /// Probe, reset, the model's table, then read back its `verify` registers. Afterwards the
    /// sensor streams frames in the table's format.
    pub fn init(&mut self, delay: &mut impl DelayNs) -> Result<(), Error<I2C::Error>> {
        self.probe()?;
        self.reset(delay)?;
        self.write_table(self.model.table)?;
        for &reg in self.model.verify {
            let wrote = table_value(self.model.table, reg).unwrap_or_default();
            let read = self.read_register(reg)?;
            if read != wrote {
                return Err(Error::Verify { reg, wrote, read });
            }
        }
        Ok(())
    }
}

/// The value that `table` writes to `reg` last, if any.
pub fn table_value(table: &[(u8, u8)], reg: u8) -> Option<u8> {
    table.iter().rev().find(|(r, _)| *r == reg).map(|&(_, v)| v)
}

/// Test helpers shared by the sensor modules: the bus transactions of a set-up.
#[cfg(test)]
pub(crate) mod expect {
    use super::{table_value, SensorModel};
    use embedded_hal_mock::eh1::i2c::Transaction;

    /// One SCCB register read.
    pub fn read(address: u8, reg: u8, value: u8) -> [Transaction; 2] {
        [
            Transaction::write(address, vec![reg]),
            Transaction::read(address, vec![value]),
        ]
    }

    /// The transactions of a successful [`super::Sensor::init`] of `m`.
    pub fn init(m: &SensorModel) -> Vec<Transaction> {
        let a = m.address;
        let mut t = [
            read(a, m.id_registers.0, m.id.0),
            read(a, m.id_registers.1, m.id.1),
        ]
        .concat();
        t.push(Transaction::write(a, vec![m.reset.0, m.reset.1]));
        t.extend(
            m.table
                .iter()
                .map(|&(r, v)| Transaction::write(a, vec![r, v])),
        );
        for &r in m.verify {
            t.extend(read(a, r, table_value(m.table, r).unwrap()));
        }
        t
    }

    /// No register of `m`'s table is written twice, and the reset is not in it.
    pub fn table_is_clean(m: &SensorModel) {
        for (i, &(r, v)) in m.table.iter().enumerate() {
            assert!(
                !m.table[..i].iter().any(|(q, _)| *q == r),
                "{}: register {r:#04x} written twice",
                m.name
            );
            assert!(
                !(r == m.reset.0 && v & m.reset.1 != 0),
                "{}: the table resets the sensor",
                m.name
            );
        }
        for r in m.verify {
            assert!(
                table_value(m.table, *r).is_some(),
                "{}: verify {r:#04x}",
                m.name
            );
        }
    }
}
