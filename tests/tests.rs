mod kernel;
mod pyramid;
