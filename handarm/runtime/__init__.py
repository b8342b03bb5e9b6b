"""What every process of the project uses at run time: logging, signals, the tick loop,
real-time scheduling, sockets and /proc. Imports nothing else of the project."""
