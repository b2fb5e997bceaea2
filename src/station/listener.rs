//! Listener actor: binds the station's TCP address and starts one [`RobotLink`] per accepted
//! connection (ops: admitted by [`super::limits::Admission`]: connection cap, per-IP rate).

use std::net::SocketAddr;

use actix::prelude::*;
use tokio::net::TcpListener;

use super::robot_link::{LinkSettings, RobotLink};
use super::trial::Trial;

/// The address the listener is bound to.
#[derive(Debug, Clone, Copy, Message)]
#[rtype(result = "SocketAddr")]
pub struct GetListenAddr;

/// The listener.
#[derive(Debug)]
pub struct Listener {
    addr: SocketAddr,
}

impl Listener {
    /// Binds `addr` (port 0 picks one) and starts accepting; must run inside an actix system.
    pub fn start_on(
        std_listener: std::net::TcpListener,
        settings: LinkSettings,
        trial: Addr<Trial>,
    ) -> std::io::Result<Addr<Listener>> {
        std_listener.set_nonblocking(true)?;
        let addr = std_listener.local_addr()?;
        let listener = TcpListener::from_std(std_listener)?;
        let admission = super::limits::Admission::new(&settings.link); // ops
        actix_rt::spawn(async move {
            let mut conn_id = 0u64;
            loop {
                match listener.accept().await {
                    Ok((stream, peer)) => {
                        conn_id += 1;
                        // ops: refuse over the limits by closing at once (before any hello)
                        let Ok(slot) = admission.admit(peer.ip(), std::time::Instant::now()) else {
                            drop(stream);
                            continue;
                        };
                        let link =
                            RobotLink::spawn(stream, conn_id, settings.clone(), trial.clone());
                        actix_rt::spawn(async move {
                            // the slot is held until the link actor stops
                            while link.connected() {
                                tokio::time::sleep(std::time::Duration::from_millis(50)).await;
                            }
                            drop(slot);
                        });
                    }
                    Err(_) => tokio::time::sleep(std::time::Duration::from_millis(50)).await,
                }
            }
        });
        Ok(Listener { addr }.start())
    }
}

impl Actor for Listener {
    type Context = Context<Self>;
}

impl Handler<GetListenAddr> for Listener {
    type Result = MessageResult<GetListenAddr>;
    fn handle(&mut self, _: GetListenAddr, _: &mut Context<Self>) -> Self::Result {
        MessageResult(self.addr)
    }
}
