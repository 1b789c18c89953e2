//! Reference sessions and their manifest (issue 6). Not filled yet.
