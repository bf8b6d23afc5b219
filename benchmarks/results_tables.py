"""placeholder while the runner is checked"""
def write_tables(section, out):
    return []
