//! LA-R retrieval metrics (thesis chapter 3).
