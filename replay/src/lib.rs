//! Replay of logged sessions through the estimators (issue 4). Not filled yet.
