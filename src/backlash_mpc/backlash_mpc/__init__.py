"""backlash_mpc"""
