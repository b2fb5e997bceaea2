//! Listener actor: binds the station's robot address and starts one [`RobotLink`] per accepted
//! connection, each admitted by [`Admission`] (the budget of connections that have not proven a
//! robot's key evicts instead of refusing, and a connection whose hello proved a key leaves it,
//! so floods without a robot's key cannot keep that robot out; docs/robot-link.md).

use std::net::SocketAddr;
use std::sync::Arc;

use actix::prelude::*;
use swarmlab_protocol::RejectReason;
use tokio::net::TcpListener;

use super::admission::{Admission, Refusals};
use super::session::RobotLink;
use super::LinkSettings;

/// The address the listener is bound to.
#[derive(Debug, Clone, Copy, Message)]
#[rtype(result = "SocketAddr")]
pub struct GetListenAddr;

/// Stop accepting (the accept task ends; open links are not touched).
#[derive(Debug, Clone, Copy, Message)]
#[rtype(result = "()")]
pub struct StopListening;

/// The listener.
#[derive(Debug)]
pub struct Listener {
    addr: SocketAddr,
    accept: Option<tokio::task::JoinHandle<()>>,
}

impl Listener {
    /// Starts accepting on `std_listener`; must run inside an actix system.
    pub fn start_on(
        std_listener: std::net::TcpListener,
        settings: LinkSettings,
    ) -> std::io::Result<Addr<Listener>> {
        std_listener.set_nonblocking(true)?;
        let addr = std_listener.local_addr()?;
        let listener = TcpListener::from_std(std_listener)?;
        let admission = Admission::new(&settings.link, settings.clock.clone());
        let refusals = Refusals::new(settings.metrics.clone());
        let clock = settings.clock.clone();
        let settings = Arc::new(settings);
        let accept = actix_rt::spawn(async move {
            let mut conn_id = 0u64;
            loop {
                match listener.accept().await {
                    Ok((stream, peer)) => {
                        conn_id += 1;
                        let admitted = admission.admit(peer.ip(), conn_id, clock.now());
                        for _ in 0..admitted.evictions {
                            refusals.refused(
                                RejectReason::Busy,
                                peer.ip(),
                                None,
                                "unproven connections over the budget or the address's share: one was evicted",
                            );
                        }
                        RobotLink::spawn(
                            stream,
                            peer,
                            conn_id,
                            settings.clone(),
                            refusals.clone(),
                            admitted,
                        );
                    }
                    Err(e) => {
                        // out of fds or similar: back off instead of spinning
                        tracing::warn!(error = %e, "robot listener: accept failed");
                        tokio::time::sleep(std::time::Duration::from_millis(50)).await;
                    }
                }
            }
        });
        Ok(Listener {
            addr,
            accept: Some(accept),
        }
        .start())
    }
}

/// The accept task runs for the life of the actor system (it does not depend on anyone
/// holding the listener's address); [`StopListening`] ends it.
impl Actor for Listener {
    type Context = Context<Self>;
}

impl Handler<GetListenAddr> for Listener {
    type Result = MessageResult<GetListenAddr>;
    fn handle(&mut self, _: GetListenAddr, _: &mut Context<Self>) -> Self::Result {
        MessageResult(self.addr)
    }
}

impl Handler<StopListening> for Listener {
    type Result = ();
    fn handle(&mut self, _: StopListening, ctx: &mut Context<Self>) {
        if let Some(a) = self.accept.take() {
            a.abort();
        }
        ctx.stop();
    }
}
