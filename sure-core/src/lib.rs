//! `sure-core`: the SURE matcher for microcontrollers.
#![no_std]
#![deny(unsafe_code)]
