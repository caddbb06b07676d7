"""backlash_pi"""
