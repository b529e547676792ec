//! Tools that make real-robot logs usable, after the paper's appendix: dead reckoning from
//! wheel encoders and a magnetometer (Kalman filter on `[yaw, yaw_rate]` with zero-velocity
//! updates and an RTS smoother), and occupancy labels from depth images.

mod dead_reckoning;
mod depth_folder;
mod depth_occupancy;
mod yaw_filter;

pub use dead_reckoning::{
    DeadReckoningConfig, DeadReckoningError, Reconstruction, SensorLog, SensorSample, calibrate_hard_iron,
    parse_sensor_csv, reconstruct,
};
pub use depth_folder::{
    AnnotateOptions, DepthFolderError, DepthRecording, RecordedFrame, annotate_recording, read_depth_folder,
};
pub use depth_occupancy::{
    DepthError, DepthFrame, DepthImage, DepthLabels, DepthOccupancyConfig, Plane, back_project,
    depth_to_occupancy, fit_plane, normals,
};
pub use yaw_filter::{YawEstimate, YawFilter, YawFilterConfig};
