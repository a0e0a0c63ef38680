# One policy step: the observation fed to the network and the action it returned.
uint64 timestamp # [us] Time since system start
string layout # Name of the observation/action layout
float32[] observation
float32[] action
