//! The `sure` matcher on an STM32H743 camera board: an OV7725 on the DCMI (the OpenMV Cam H7
//! pin-out, wired the same way to a NUCLEO-H743ZI2), frames captured by DMA into SRAM1/SRAM2
//! while the previous one is matched, the match loop shared with the QEMU image
//! (`sure_match_loop`: keyframe, int8 network, refinement, filter, re-key, capture faults),
//! the defmt log over RTT, and the stage costs in real cycles from the DWT.
//!
//! Not run here: no board is attached to the machines that build it. CI builds it with the
//! shipped model and checks its memory map (scripts/size-report-h7.sh); the loop it runs is
//! the one the QEMU tests check. README.md in this folder has the wiring and the `probe-rs`
//! command.
#![no_std]
#![no_main]
#![deny(unsafe_code)]

mod camera;
mod clock;
mod memory;

use cortex_m_rt::{entry, exception, ExceptionFrame};
use defmt_rtt as _; // global logger: defmt over RTT, read by probe-rs
use embassy_stm32::gpio::{Level, Output, Speed};
use embassy_stm32::i2c::{self, I2c};
use embassy_stm32::rcc::{self, Mco, McoConfig, McoPrescaler};
use embassy_stm32::time::Hertz;
use embassy_stm32::{bind_interrupts, dcmi, dma, peripherals};
use embedded_hal::delay::DelayNs;
use sure_camera::dcmi::DcmiCamera;
use sure_camera::dma::Capture;
use sure_camera::ov7725;
use sure_core::quantized::quant_arena_bytes;
use sure_core::Config;
use sure_match_loop::{self as app, stack, Clock, LoopConfig, NoResults, Outcome};

/// QVGA, what the OV7725 table delivers and the shipped model is trained at.
const WIDTH: usize = ov7725::WIDTH;
const HEIGHT: usize = ov7725::HEIGHT;
/// One gray frame (the DCMI keeps the luma bytes).
pub const FRAME_BYTES: usize = WIDTH * HEIGHT;
/// The int8 arena for the `tiny` config, planned at build time.
pub const ARENA_BYTES: usize = quant_arena_bytes(&Config::TINY, WIDTH, HEIGHT, true);
/// Core clock set by [`clocks`].
const SYSCLK_HZ: u32 = 480_000_000;

/// The int8 model in flash.
static MODEL: &memory::Aligned<[u8]> = &memory::Aligned(*include_bytes!(env!("SURE_MODEL_PATH")));

bind_interrupts!(struct Irqs {
    DCMI => dcmi::InterruptHandler<peripherals::DCMI>;
    DMA1_STREAM0 => dma::InterruptHandler<peripherals::DMA1_CH0>;
});

/// 480 MHz from the internal 64 MHz HSI (no board-specific crystal): PLL1 64 / 4 x 60 =
/// 960 MHz VCO, P / 2 = 480 MHz core, Q / 8 = 120 MHz (MCO1 / 5 = the sensor's 24 MHz XCLK);
/// AXI/AHB 240 MHz, APBs 120 MHz; voltage scale 0, which 480 MHz needs (revision V parts; the
/// H743's core supply is its LDO, there is no SMPS to choose).
fn clocks() -> embassy_stm32::Config {
    use rcc::*;
    let mut config = embassy_stm32::Config::default();
    config.rcc.hsi = Some(HSIPrescaler::DIV1);
    config.rcc.csi = true;
    config.rcc.pll1 = Some(Pll {
        source: PllSource::HSI,
        prediv: PllPreDiv::DIV4,
        mul: PllMul::MUL60,
        fracn: None,
        divp: Some(PllDiv::DIV2),
        divq: Some(PllDiv::DIV8),
        divr: None,
    });
    config.rcc.sys = Sysclk::PLL1_P;
    config.rcc.ahb_pre = AHBPrescaler::DIV2;
    config.rcc.apb1_pre = APBPrescaler::DIV2;
    config.rcc.apb2_pre = APBPrescaler::DIV2;
    config.rcc.apb3_pre = APBPrescaler::DIV2;
    config.rcc.apb4_pre = APBPrescaler::DIV2;
    config.rcc.voltage_scale = VoltageScale::Scale0;
    config
}

#[entry]
fn main() -> ! {
    stack::paint();
    let Some(mut core) = cortex_m::Peripherals::take() else {
        fail("core peripherals taken twice")
    };
    core.SCB.enable_icache();
    core.SCB.enable_dcache(&mut core.CPUID);
    let p = embassy_stm32::init(clocks());
    let clock = clock::Dwt::start(&mut core.DCB, &mut core.DWT);
    let mut delay = clock::CycleDelay { hz: SYSCLK_HZ };
    let Some(bufs) = memory::take() else {
        fail("buffers taken twice")
    };

    let blob = &MODEL.0;
    let Ok(model) = app::int8_model(blob) else {
        fail("no int8 model")
    };
    let cfg = LoopConfig::new(WIDTH, HEIGHT);
    app::log_start(blob, ARENA_BYTES, &cfg);
    defmt::info!("board: STM32H743, core {=u32} Hz", SYSCLK_HZ);
    let t0 = clock.now();
    let mut slot = None;
    let Ok(qm) = app::new_matcher(&model, &mut bufs.arena[..], &mut slot, WIDTH, HEIGHT) else {
        fail("no matcher")
    };
    defmt::info!(
        "matcher: QuantMatcher::new_in {=u64} cycles, {=usize} B matcher state, stack peak so far {=usize} B",
        clock.counts(clock.now() - t0),
        core::mem::size_of_val(qm),
        stack::peak_bytes()
    );

    // The sensor: 24 MHz XCLK on PA8, out of power-down (PD7 low) and reset (PA10 high),
    // then its QVGA YUV table over SCCB on I2C1 (PB8 SCL, PB9 SDA).
    let mut mco = McoConfig::default();
    mco.prescaler = McoPrescaler::DIV5;
    let _xclk = Mco::new(p.MCO1, p.PA8, rcc::Mco1Source::PLL1_Q, mco);
    let _pwdn = Output::new(p.PD7, Level::Low, Speed::Low);
    let _reset = Output::new(p.PA10, Level::High, Speed::Low);
    delay.delay_ms(10);
    let mut i2c_config = i2c::Config::default();
    i2c_config.frequency = Hertz(100_000);
    let mut sensor = ov7725::new(I2c::new_blocking(p.I2C1, p.PB8, p.PB9, i2c_config));
    if let Err(e) = sensor.init(&mut delay) {
        defmt::error!("camera: OV7725 set-up failed: {}", e);
        fail("no camera")
    }
    defmt::info!("camera: OV7725 at QVGA YUV, DCMI byte select (luma)");

    // D0..D7 = PC6 PC7 PE0 PE1 PE4 PB6 PE5 PE6, VSYNC PB7, HSYNC PA4, PIXCLK PA6.
    let dcmi = dcmi::Dcmi::new_8bit(
        p.DCMI,
        p.DMA1_CH0,
        Irqs,
        p.PC6,
        p.PC7,
        p.PE0,
        p.PE1,
        p.PE4,
        p.PB6,
        p.PE5,
        p.PE6,
        p.PB7,
        p.PA4,
        p.PA6,
        dcmi::Config::default(),
    );
    let camera = DcmiCamera::new(camera::H7Dcmi::new(dcmi, core.SCB), WIDTH, HEIGHT);
    let bufs_dma: [&'static mut [u8]; 2] = [&mut bufs.frame_a[..], &mut bufs.frame_b[..]];
    let mut capture = match Capture::new(camera, bufs_dma) {
        Ok(c) => c,
        Err(e) => {
            defmt::error!("cannot start the capture: {}", e);
            fail("no capture")
        }
    };
    stack::paint();
    let classify = |e: &_| match sure_camera::dcmi::fault_of(e) {
        Some(f) => Outcome::Fault(f),
        None => Outcome::Fatal,
    };
    // A camera has no end of stream: `run` returns only on a state it cannot go on from.
    let summary = app::run(
        qm,
        &mut capture,
        &mut delay,
        &clock,
        &mut NoResults,
        &cfg,
        classify,
    );
    if let Ok(s) = summary {
        s.log(&clock, 0);
    }
    defmt::info!("stack: peak {=usize} B", stack::peak_bytes());
    fail("the match loop stopped")
}

/// Logs `why` and parks the core (a watchdog, where the product has one, resets it).
fn fail(why: &str) -> ! {
    defmt::error!("stopped: {=str}", why);
    loop {
        cortex_m::asm::wfi();
    }
}

// SAFETY (the `unsafe fn`): cortex-m-rt requires the HardFault handler to be declared
// unsafe; it only logs and parks the core.
#[allow(unsafe_code)]
#[exception]
unsafe fn HardFault(frame: &ExceptionFrame) -> ! {
    defmt::error!("hard fault at pc={=u32:#010x}", frame.pc());
    fail("hard fault")
}

#[defmt::panic_handler]
fn defmt_panic() -> ! {
    fail("defmt panic")
}

/// Core panics: the location only, so that `core::fmt` stays out of flash.
#[panic_handler]
fn panic(info: &core::panic::PanicInfo) -> ! {
    match info.location() {
        Some(l) => defmt::error!("panicked at {=str}:{=u32}", l.file(), l.line()),
        None => defmt::error!("panicked"),
    }
    fail("panic")
}
