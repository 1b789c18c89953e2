//! zenoh → MCAP recorder (issue 3). Not filled yet: this crate exists so the workspace layout is complete.
