//! LA-RC route metrics (thesis chapter 4).
