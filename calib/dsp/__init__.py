"""Signal primitives: Fourier transforms, the exact narrow-band DTFT, the one resampling core, band signals,
the distance spectrum."""
