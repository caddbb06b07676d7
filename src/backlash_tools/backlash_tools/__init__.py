"""backlash_tools"""
