//! `larc node STAGE`: stages as Zenoh nodes (being written; the command reports so).
