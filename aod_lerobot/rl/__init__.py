"""Training loops over torchrl (one module per algorithm over shared pieces: env factory, collector,
checkpointing, logging); `aod train <algo>` is `aod_lerobot.rl.train`."""
