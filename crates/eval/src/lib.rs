//! span-nav's evaluation: the navigation metrics (`metrics`) and their episode-file reader
//! (`episodes`) behind `eval metrics`, the closed-loop benchmark (`closed_loop`) behind
//! `eval closed-loop`, and the open-loop check on recorded episodes (`open_loop`) behind
//! `eval open-loop`; and DAgger data collection in the closed loop (`dagger`) behind
//! `eval dagger`.

pub mod closed_loop;
pub mod dagger;
pub mod episodes;
pub mod metrics;
pub mod open_loop;
