"""The dense-to-sparse adapter: running PMatch over images and pairs into sparse matches."""
