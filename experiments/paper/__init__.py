"""The paper's reward tables: what each table trains (:mod:`.tables`) and the paper's own numbers
beside which it reports ours (:mod:`.numbers`)."""
