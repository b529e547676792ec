//! span-nav's evaluation. So far: the navigation metrics (`metrics`) and their episode-file
//! reader (`episodes`) behind `eval metrics`.

pub mod episodes;
pub mod metrics;
