//! Time-history plots (placeholder, filled in below).
