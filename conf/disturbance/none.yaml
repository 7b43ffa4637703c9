components: []
