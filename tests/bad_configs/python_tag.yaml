name: python tag
model: !!python/object/apply:os.system ["echo owned"]
