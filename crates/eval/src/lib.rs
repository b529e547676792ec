//! span-nav's evaluation: the navigation metrics (`metrics`) and their episode-file reader
//! (`episodes`) behind `eval metrics`, and the closed-loop benchmark (`closed_loop`) behind
//! `eval closed-loop`.

pub mod closed_loop;
pub mod episodes;
pub mod metrics;
