"""The contract shared by the controller (`abs_hil`) and the rig firmware (`rig_sim`)."""
