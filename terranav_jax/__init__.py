"""terranav_jax: rough-terrain UGV navigation in MuJoCo MJX with a DifeNet dueling DQN."""

__version__ = "0.1.0"
