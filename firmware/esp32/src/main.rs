//! ESP32 board support for the swarmlab robot: implements the core's hardware traits with
//! esp-idf-svc / esp-idf-hal and runs `Robot::poll` in a loop. No logic lives here.
//!
//! Pins (the paper's robot): left servo GPIO25, right servo GPIO26 (LEDC, 50 Hz), battery
//! divider on GPIO34 (ADC1), status LED GPIO2.

use std::net::SocketAddr;

use esp_idf_hal::adc::attenuation::DB_11;
use esp_idf_hal::adc::oneshot::config::AdcChannelConfig;
use esp_idf_hal::adc::oneshot::{AdcChannelDriver, AdcDriver};
use esp_idf_hal::delay::FreeRtos;
use esp_idf_hal::gpio::{Gpio2, Gpio34, Output, PinDriver};
use esp_idf_hal::ledc::{config::TimerConfig, LedcDriver, LedcTimerDriver, Resolution};
use esp_idf_hal::peripherals::Peripherals;
use esp_idf_hal::units::Hertz;
use esp_idf_svc::eventloop::EspSystemEventLoop;
use esp_idf_svc::nvs::{EspDefaultNvsPartition, EspNvs, NvsDefault};
use esp_idf_svc::wifi::{ClientConfiguration, Configuration, EspWifi};

use swarmlab_robot_core::hal::{
    BatteryAdc, ByteStream, CalibrationStore, ConnectStatus, StatusLed, StoreError, StreamError,
};
use swarmlab_robot_core::std_net::{StdClock, TcpByteStream};
use swarmlab_robot_core::hal::Clock;
use swarmlab_robot_core::{Calibration, Hardware, Robot, RobotConfig, Secret};

#[toml_cfg::toml_config]
pub struct Config {
    #[default("")]
    wifi_ssid: &'static str,
    #[default("")]
    wifi_psk: &'static str,
    #[default("192.0.2.10:7400")]
    station_addr: &'static str,
    #[default(1)]
    robot_id: u16,
    #[default("")]
    robot_secret: &'static str,
    #[default(2.0)]
    battery_divider: f32,
}

/// TCP over Wi-Fi: the core's std TcpByteStream, plus Wi-Fi (re)association.
struct WifiStream {
    wifi: EspWifi<'static>,
    tcp: TcpByteStream,
}

impl ByteStream for WifiStream {
    fn connect(&mut self) -> Result<(), StreamError> {
        if !self.wifi.is_connected().unwrap_or(false) {
            // Non-blocking: association proceeds in the background; the link state machine
            // times the attempt out and retries with backoff.
            let _ = self.wifi.connect();
            return Ok(());
        }
        self.tcp.connect()
    }
    fn status(&mut self) -> ConnectStatus {
        if !self.wifi.is_connected().unwrap_or(false) {
            return ConnectStatus::Connecting;
        }
        match self.tcp.status() {
            // Wi-Fi came up after connect(): start TCP now
            ConnectStatus::Disconnected => {
                let _ = self.tcp.connect();
                self.tcp.status()
            }
            s => s,
        }
    }
    fn read(&mut self, buf: &mut [u8]) -> Result<usize, StreamError> {
        self.tcp.read(buf)
    }
    fn write(&mut self, buf: &[u8]) -> Result<usize, StreamError> {
        self.tcp.write(buf)
    }
    fn close(&mut self) {
        self.tcp.close();
    }
}

struct Battery<'d> {
    adc: AdcChannelDriver<'d, Gpio34, &'d AdcDriver<'d, esp_idf_hal::adc::ADC1>>,
    divider: f32,
}

impl BatteryAdc for Battery<'_> {
    type Error = esp_idf_svc::sys::EspError;
    fn read_volts(&mut self) -> Result<f32, Self::Error> {
        let mv = self.adc.read()?; // calibrated millivolts
        Ok(f32::from(mv) * self.divider / 1000.0)
    }
}

struct Led<'d>(PinDriver<'d, Gpio2, Output>);

impl StatusLed for Led<'_> {
    fn set(&mut self, on: bool) {
        let _ = if on { self.0.set_high() } else { self.0.set_low() };
    }
}

/// Calibration in NVS as 2 x (trim_us, gain, deadband_us, inverted) little-endian.
struct NvsStore(EspNvs<NvsDefault>);

impl CalibrationStore for NvsStore {
    fn load(&mut self) -> Option<Calibration> {
        let mut buf = [0u8; 26];
        let bytes = self.0.get_blob("calib", &mut buf).ok()??;
        if bytes.len() != 26 {
            return None;
        }
        let mut cal = Calibration::default();
        for (i, w) in cal.wheels.iter_mut().enumerate() {
            let b = &bytes[i * 13..(i + 1) * 13];
            let f = |k: usize| f32::from_le_bytes([b[k], b[k + 1], b[k + 2], b[k + 3]]);
            w.trim_us = f(0);
            w.gain = f(4);
            w.deadband_us = f(8);
            w.inverted = b[12] != 0;
        }
        Some(cal)
    }
    fn store(&mut self, cal: &Calibration) -> Result<(), StoreError> {
        let mut buf = [0u8; 26];
        for (i, w) in cal.wheels.iter().enumerate() {
            let b = &mut buf[i * 13..(i + 1) * 13];
            b[0..4].copy_from_slice(&w.trim_us.to_le_bytes());
            b[4..8].copy_from_slice(&w.gain.to_le_bytes());
            b[8..12].copy_from_slice(&w.deadband_us.to_le_bytes());
            b[12] = u8::from(w.inverted);
        }
        self.0.set_blob("calib", &buf).map_err(|_| StoreError::Io)
    }
}

fn main() -> Result<(), esp_idf_svc::sys::EspError> {
    esp_idf_svc::sys::link_patches();
    esp_idf_svc::log::EspLogger::initialize_default();
    let cfg = CONFIG;

    let p = Peripherals::take()?;
    let sysloop = EspSystemEventLoop::take()?;
    let nvs_part = EspDefaultNvsPartition::take()?;

    let mut wifi = EspWifi::new(p.modem, sysloop, Some(nvs_part.clone()))?;
    wifi.set_configuration(&Configuration::Client(ClientConfiguration {
        ssid: cfg.wifi_ssid.try_into().unwrap_or_default(),
        password: cfg.wifi_psk.try_into().unwrap_or_default(),
        ..Default::default()
    }))?;
    wifi.start()?;
    let _ = wifi.connect();

    let station: SocketAddr = cfg
        .station_addr
        .parse()
        .unwrap_or_else(|_| SocketAddr::from(([192, 0, 2, 10], 7400)));

    let timer = LedcTimerDriver::new(
        p.ledc.timer0,
        &TimerConfig::new().frequency(Hertz(50)).resolution(Resolution::Bits14),
    )?;
    let left = LedcDriver::new(p.ledc.channel0, &timer, p.pins.gpio25)?;
    let right = LedcDriver::new(p.ledc.channel1, &timer, p.pins.gpio26)?;

    let adc1 = AdcDriver::new(p.adc1)?;
    let adc_cfg = AdcChannelConfig { attenuation: DB_11, calibration: true, ..Default::default() };
    let battery = Battery { adc: AdcChannelDriver::new(&adc1, p.pins.gpio34, &adc_cfg)?, divider: cfg.battery_divider };

    let led = Led(PinDriver::output(p.pins.gpio2)?);
    let store = NvsStore(EspNvs::new(nvs_part, "swarmlab", true)?);

    let mut rc = RobotConfig::new(cfg.robot_id);
    rc.secret = Secret::new(cfg.robot_secret.as_bytes());
    // connection nonces must be unpredictable: seed them from the hardware RNG (true random
    // while the radio is on, which it is after the WiFi connect above)
    for chunk in rc.nonce_seed.chunks_mut(4) {
        // SAFETY: esp_random has no preconditions; it reads the hardware RNG register.
        #[allow(unsafe_code)]
        let r = unsafe { esp_idf_svc::sys::esp_random() };
        chunk.copy_from_slice(&r.to_le_bytes()[..chunk.len()]);
    }
    rc.firmware = swarmlab_robot_core::protocol::bounded(concat!("swarmlab-esp32 ", env!("CARGO_PKG_VERSION")));

    let hw = Hardware {
        stream: WifiStream { wifi, tcp: TcpByteStream::new(station) },
        left,
        right,
        battery,
        led,
        store,
    };
    let mut robot = Robot::new(rc, hw);
    let clock = StdClock::new();
    log::info!("swarmlab robot {} -> {}", cfg.robot_id, station);
    loop {
        robot.poll(clock.now_ms());
        FreeRtos::delay_ms(5);
    }
}
